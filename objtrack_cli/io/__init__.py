"""Edges: bag reading, image decoding, detectors, writers. The core never imports these."""
