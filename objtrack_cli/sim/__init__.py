"""`objtrack simulate`: rendered RGB-D sequences with exact ground truth (needs `pip install .[sim]`)."""
