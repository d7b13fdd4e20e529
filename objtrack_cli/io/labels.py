"""Class names: COCO-80 (YOLO family), torchvision's COCO-91 ids (R-CNN exports), label files."""

from __future__ import annotations

import json
from pathlib import Path

from objtrack_cli.errors import ConfigError
from objtrack_cli.io.inputs import check_input
from objtrack_cli.numbers import BadNumber, number

COCO80 = (
    "person bicycle car motorcycle airplane bus train truck boat traffic_light fire_hydrant stop_sign "
    "parking_meter bench bird cat dog horse sheep cow elephant bear zebra giraffe backpack umbrella "
    "handbag tie suitcase frisbee skis snowboard sports_ball kite baseball_bat baseball_glove skateboard "
    "surfboard tennis_racket bottle wine_glass cup fork knife spoon bowl banana apple sandwich orange "
    "broccoli carrot hot_dog pizza donut cake chair couch potted_plant bed dining_table toilet tv laptop "
    "mouse remote keyboard cell_phone microwave oven toaster sink refrigerator book clock vase scissors "
    "teddy_bear hair_drier toothbrush"
)
COCO80 = [name.replace("_", " ") for name in COCO80.split()]
# torchvision detection models label with the original 91 COCO category ids (0 = background).
_COCO91_GAPS = (12, 26, 29, 30, 45, 66, 68, 69, 71, 83)


def coco91() -> list[str]:
    names = ["__background__"]
    it = iter(COCO80)
    for i in range(1, 91):
        names.append("N/A" if i in _COCO91_GAPS else next(it))
    return names


MAX_CLASS_ID = 1 << 20  # an {id: name} mapping beyond this is a damaged file, not a model


# Settings, labels, maps and ground truth are text files: a 20,000-object map is ~20 MB,
# so 256 MiB holds maps of ~250,000 objects
MAX_TEXT_BYTES = 256 << 20


def read_text(p: Path, what: str, pipes: bool = True) -> str:
    """A text file in UTF-8 (with or without a byte order mark) or UTF-16 (with one), as
    Windows editors save it. A device, a folder or a socket is refused (io/inputs.check_input);
    a pipe (`--config <(...)`) is read unless `pipes` is False."""
    check_input(p, what, pipes=pipes)
    try:
        with p.open("rb") as f:
            raw = f.read(MAX_TEXT_BYTES + 1)
    except OSError as err:
        raise ConfigError(f"{what} {p}: cannot read ({err.strerror or err})") from err
    if len(raw) > MAX_TEXT_BYTES:  # an endless pipe (`<(yes)`) would take all the memory
        raise ConfigError(f"{what} {p}: more than {MAX_TEXT_BYTES >> 20} MiB of text")
    encoding = "utf-16" if raw[:2] in (b"\xff\xfe", b"\xfe\xff") else "utf-8-sig"
    try:
        return raw.decode(encoding)
    except UnicodeDecodeError as err:
        raise ConfigError(f"{what} {p}: not UTF-8 or UTF-16 text ({err.reason})") from err


def read_labels(path: str | Path) -> list[str]:
    """One name per line, or a JSON list, or a JSON {id: name} object."""
    p = Path(path)
    # a regular file: the detector and the run each read the labels (a pipe gives its text once)
    text = read_text(p, "--labels", pipes=False)
    text_s = text.strip()
    if text_s.startswith(("[", "{")):
        try:
            data = json.loads(text_s)
        except (ValueError, RecursionError) as err:  # ValueError: a 5000-digit number too
            raise ConfigError(f"--labels {p}: invalid JSON ({err})") from err
        try:
            names = names_from(data)
        except ValueError as err:
            raise ConfigError(f"--labels {p}: {err}") from err
    else:
        names = [line.strip() for line in text.splitlines() if line.strip()]
    if not names:
        raise ConfigError(f"--labels {p}: no class names in file")
    return names


def names_from(data) -> list[str]:
    """Class names from a JSON/metadata list, or an {id: name} mapping (gaps named class_<id>).
    Raises ValueError (BadNumber) for anything else: ids that are not whole numbers in
    [0, 2^20), names that are not text."""
    if isinstance(data, dict):
        by_id = {}
        for k, v in data.items():
            key = int(
                number(
                    k, f"class id {k!r}", integer=True, at_least=0, below=MAX_CLASS_ID, text=True
                )
            )
            if not isinstance(v, str) or not v.strip():
                raise BadNumber(f"the name of class {key} must be text, got {v!r}")
            by_id[key] = v
        names = [f"class_{i}" for i in range(max(by_id) + 1 if by_id else 0)]
        for k, v in by_id.items():
            names[k] = v
        return names
    if isinstance(data, list):
        bad = [v for v in data if not isinstance(v, str) or not v.strip()]
        if bad:
            raise BadNumber(f"class names must be text, got {bad[0]!r}")
        return list(data)
    raise BadNumber(
        f"expected a list of names or an {{id: name}} object, got {type(data).__name__}"
    )


def name_of(names: list[str], class_id: int) -> str:
    return names[class_id] if 0 <= class_id < len(names) else f"class_{class_id}"
