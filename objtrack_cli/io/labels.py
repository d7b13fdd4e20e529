"""Class names: COCO-80 (YOLO family), torchvision's COCO-91 ids (R-CNN exports), label files."""

from __future__ import annotations

import json
from pathlib import Path

from objtrack_cli.errors import ConfigError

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


def read_labels(path: str | Path) -> list[str]:
    """One name per line, or a JSON list, or a JSON {id: name} object."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise ConfigError(f"--labels {p}: cannot read ({err.strerror})") from err
    text_s = text.strip()
    if text_s.startswith(("[", "{")):
        try:
            data = json.loads(text_s)
        except json.JSONDecodeError as err:
            raise ConfigError(f"--labels {p}: invalid JSON ({err})") from err
        return names_from(data)
    names = [line.strip() for line in text.splitlines() if line.strip()]
    if not names:
        raise ConfigError(f"--labels {p}: no class names in file")
    return names


def names_from(data) -> list[str]:
    """Class names from a JSON/metadata list, or an {id: name} mapping (gaps named class_<id>)."""
    if isinstance(data, dict):
        size = max(int(k) for k in data) + 1 if data else 0
        names = [f"class_{i}" for i in range(size)]
        for k, v in data.items():
            names[int(k)] = str(v)
        return names
    return [str(v) for v in data]


def name_of(names: list[str], class_id: int) -> str:
    return names[class_id] if 0 <= class_id < len(names) else f"class_{class_id}"
