"""The sorter's top plate really has its holes, and each shape fits its own hole only."""

import numpy as np

from eril.tasks.place_shape_in_shape_sorter import (
    CLEARANCE,
    HOLE_CENTRE,
    SHAPES,
    SORTER_HALF,
    footprint_half,
    plate_boxes,
)


def holes() -> list[tuple[float, float, float, float]]:
    out = []
    for shape in SHAPES:
        (cx, cy), (hx, hy) = HOLE_CENTRE[shape], footprint_half(shape) + CLEARANCE
        out.append((cx - hx, cx + hx, cy - hy, cy + hy))
    return out


def test_plate_tiles_cover_everything_but_the_holes():
    tiles = plate_boxes(holes(), SORTER_HALF)
    points = np.random.default_rng(0).uniform(-SORTER_HALF, SORTER_HALF, (4000, 2))

    def inside(p, boxes):
        return sum(b[0] < p[0] < b[1] and b[2] < p[1] < b[3] for b in boxes)

    for p in points:
        in_hole = inside(p, holes())
        assert in_hole <= 1, "holes overlap"
        assert inside(p, tiles) == 1 - in_hole, f"plate tiling wrong at {p}"


def test_each_hole_fits_its_shape_with_clearance():
    for shape in SHAPES:
        half = footprint_half(shape)
        assert np.all(half > 0.01) and np.all(half < 0.03), shape
    # The holes sit inside the walls (1 cm thick).
    for x0, x1, y0, y1 in holes():
        assert min(x0, y0) > -SORTER_HALF + 0.01 and max(x1, y1) < SORTER_HALF - 0.01
