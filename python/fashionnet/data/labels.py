"""Label vocabularies: DeepFashion categories, landmark slots, CTU mapping, in-lab columns.

All category indices here are 0-based positions in DeepFashion's list_category_cloth.txt
(which numbers them from 1). Clothes types are DeepFashion's: 1 upper, 2 lower, 3 full body.
"""

from __future__ import annotations

import numpy as np

UPPER, LOWER, FULL = 1, 2, 3
CLOTHES_TYPES = (UPPER, LOWER, FULL)

CATEGORY_NAMES: tuple[str, ...] = (
    "Anorak", "Blazer", "Blouse", "Bomber", "Button-Down", "Cardigan", "Flannel", "Halter",
    "Henley", "Hoodie", "Jacket", "Jersey", "Parka", "Peacoat", "Poncho", "Sweater", "Tank",
    "Tee", "Top", "Turtleneck", "Capris", "Chinos", "Culottes", "Cutoffs", "Gauchos", "Jeans",
    "Jeggings", "Jodhpurs", "Joggers", "Leggings", "Sarong", "Shorts", "Skirt", "Sweatpants",
    "Sweatshorts", "Trunks", "Caftan", "Cape", "Coat", "Coverup", "Dress", "Jumpsuit", "Kaftan",
    "Kimono", "Nightdress", "Onesie", "Robe", "Romper", "Shirtdress", "Sundress",
)  # fmt: skip
NUM_CATEGORIES = len(CATEGORY_NAMES)
NUM_ATTRIBUTES = 1000
CATEGORY_INDEX: dict[str, int] = {name: i for i, name in enumerate(CATEGORY_NAMES)}
LAST_UPPER, LAST_LOWER = 19, 35  # 0-based: 0..19 upper, 20..35 lower, 36..49 full body


def category_type(index: int) -> int:
    """Clothes type (1 upper, 2 lower, 3 full) of a 0-based DeepFashion category index."""
    if not 0 <= index < NUM_CATEGORIES:
        raise ValueError(f"category index must be in [0, {NUM_CATEGORIES}), got {index!r}")
    if index <= LAST_UPPER:
        return UPPER
    return LOWER if index <= LAST_LOWER else FULL


NUM_LANDMARKS = 8
LANDMARK_NAMES: tuple[str, ...] = (
    "collar_left", "collar_right", "sleeve_left", "sleeve_right",
    "waistline_left", "waistline_right", "hem_left", "hem_right",
)  # fmt: skip
LANDMARK_SHORT: tuple[str, ...] = ("lc", "rc", "ls", "rs", "lw", "rw", "lh", "rh")

#: Slots filled by the landmarks of each clothes type, in DeepFashion's file order.
SLOTS_BY_TYPE: dict[int, tuple[int, ...]] = {
    UPPER: (0, 1, 2, 3, 6, 7),
    LOWER: (4, 5, 6, 7),
    FULL: (0, 1, 2, 3, 4, 5, 6, 7),
}

#: Left/right slot pairs (swap them when an image is mirrored).
LEFT_RIGHT_PAIRS = ((0, 1), (2, 3), (4, 5), (6, 7))

# DeepFashion landmark visibility codes.
VIS_VISIBLE, VIS_OCCLUDED, VIS_CUT_OFF = 0, 1, 2

#: CTU garment type -> DeepFashion categories that count as correct (SPEC §2.4, paper Table XI).
CTU_TYPES: tuple[str, ...] = (
    "bluse", "hoody", "pants", "polo", "polo-long", "skirt", "tshirt", "tshirt-long", "towel",
)  # fmt: skip
CTU_TO_DEEPFASHION: dict[str, tuple[str, ...]] = {
    "bluse": ("Blouse",),
    "hoody": ("Hoodie", "Sweater"),
    "pants": ("Jeans", "Jeggings", "Joggers", "Leggings"),
    "polo": ("Tee", "Button-Down"),
    "polo-long": ("Button-Down", "Henley", "Jacket"),
    "skirt": ("Skirt",),
    "tshirt": ("Tee",),
    "tshirt-long": ("Cardigan", "Sweater", "Tee"),
    "towel": (),
}
CTU_CATEGORY_SETS: dict[str, frozenset[int]] = {
    t: frozenset(CATEGORY_INDEX[n] for n in names) for t, names in CTU_TO_DEEPFASHION.items()
}
#: Clothes type of each CTU garment type (towels: treated as full-body, never scored).
CTU_CLOTHES_TYPE: dict[str, int] = {
    "bluse": UPPER, "hoody": UPPER, "polo": UPPER, "polo-long": UPPER, "tshirt": UPPER,
    "tshirt-long": UPPER, "pants": LOWER, "skirt": LOWER, "towel": FULL,
}  # fmt: skip


def category_set_mask(indices) -> np.ndarray:
    """(50,) bool mask with True at the given 0-based category indices."""
    mask = np.zeros(NUM_CATEGORIES, dtype=bool)
    mask[list(indices)] = True
    return mask


# In-lab info.csv layout (SPEC §2.3).
INLAB_BBOX_COLUMNS = ("x_1", "y_1", "x_2", "y_2")
INLAB_LANDMARK_X = tuple(f"lm_{s}_x" for s in LANDMARK_SHORT)
INLAB_LANDMARK_Y = tuple(f"lm_{s}_y" for s in LANDMARK_SHORT)
INLAB_VIS_COLUMNS = tuple(f"lm_{s}_vis" for s in LANDMARK_SHORT)
INLAB_IN_PIC_COLUMNS = tuple(f"lm_{s}_in_pic" for s in LANDMARK_SHORT)
INLAB_ATTR_COLUMNS = tuple(f"attr_{i}" for i in range(NUM_ATTRIBUTES))
INLAB_COLUMNS: tuple[str, ...] = (
    ("image_name", *INLAB_BBOX_COLUMNS, "evaluation_status")
    + ("category_label", "category_name", "category_type")
    + tuple(c for pair in zip(INLAB_LANDMARK_X, INLAB_LANDMARK_Y, strict=True) for c in pair)
    + INLAB_VIS_COLUMNS
    + INLAB_IN_PIC_COLUMNS
    + INLAB_ATTR_COLUMNS
)
#: in-lab category_type (0 upper, 1 lower, 2 full) -> DeepFashion clothes type.
INLAB_TYPE_OFFSET = 1

SPLITS = ("train", "val", "test")
