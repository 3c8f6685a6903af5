"""place_shape_in_shape_sorter: put the named shape through its hole in the sorter (RLBench, 5 variations).

Sorter (static): a hollow box 0.2 x 0.2 x 0.18 m, as RLBench: four walls and a top plate
(1 cm thick) with 5 holes, all boxes. Each hole is the bounding rectangle of its shape plus
5 mm clearance per side (a cube hole for the cylinder, RLBench's round one would need many
more convex pieces); the rectangles still make yaw matter: the cube fits up to about 13 deg
off, the triangle only in 2 of its 6 yaws. Shapes (graspable, 0.04 m tall, 0.05 kg): cube
0.044 m, cylinder 0.044 m diameter, triangular prism (side 0.048 m, one convex mesh), star
(a six-pointed star: two overlapping triangular prisms, side 0.042 m) and moon (a crescent
of 5 small boxes on an arc). Variation v: shape ("cube", "cylinder", "triangular prism",
"star", "moon")[v]; all 5 are always present, at random yaw, in a 0.30 x 0.20 m area in
front of the sorter (RLBench: 0.42 x 0.30; trimmed to the Panda's reach and kept 0.11 m off
the sorter so the 0.2 m wide hand never reaches over it), at least 0.1 m apart (RLBench:
0.05; closer shapes would be touched by the open fingers).
The shapes' contacts are stiffer than MuJoCo's default (time constant 5 ms): the Panda's
fingers close at about 2 m/s and would sink 4 mm into a light shape, catch a slanted edge and
squeeze it away (or kick it off at release).
Demo: 0.075 m above the grasp point, grasp yaw chosen with ``near_yaw`` under the symmetry of
the grasp, so the wrist turns least; the fingers close on parallel flat faces: across the
centre (cube, cylinder, prism), across one of the star's six arms, across the middle of the
moon's arc; down to the grasp point, close, IC; straight up to h 0.25 (RLBench lifts 0.075
m; the sorter is 0.18 m tall), IC; 0.05 m above the drop point, the shape aligned to its
hole; the drop point (shape bottom 2 cm above the top plate), open, IC. The held shape's
offset from the gripper is measured at run time so it drops centred.
Success: the chosen shape's centre in the detection volume at the bottom inside the sorter.
"""

from __future__ import annotations

import mujoco
import numpy as np

from eril.robot import panda
from eril.sim.executor import PandaSim
from eril.sim.rotations import wxyz_to_mat, xyzw_to_wxyz
from eril.tasks.base import TABLE_Z, Task, Waypoint, near_yaw, top_down_quat

SHAPES = ("cube", "cylinder", "triangular_prism", "star", "moon")
HALF_H = 0.02  # m, every shape is 0.04 m tall
SHAPE_MASS = 0.05  # kg
SHAPE_TIMECONST = 0.005  # s, contact time constant of the shapes (MuJoCo's default: 0.02)
# Yaw symmetry of each shape in its rectangular hole (rad); the cylinder fits at any yaw.
HOLE_SYMMETRY = {"cube": np.pi / 2, "cylinder": 0.0, "triangular_prism": np.pi, "star": np.pi / 3, "moon": np.pi}
SORTER_CENTRE = (0.0, 0.13)  # m, root frame
SORTER_HALF, SORTER_HEIGHT, WALL = 0.1, 0.18, 0.01  # m
HOLE_CENTRE = {
    "cube": (-0.06, 0.06),
    "cylinder": (0.06, 0.06),
    "triangular_prism": (-0.06, -0.06),
    "star": (0.06, -0.06),
    "moon": (0.0, 0.0),
}  # m, sorter frame
CLEARANCE = 0.005  # m per side
AREA_X, AREA_Y = (-0.15, 0.15), (-0.28, -0.08)  # m, root frame spawn area
MIN_DISTANCE = 0.1  # m
ABOVE, CARRY_H, DROP_HOVER, DROP_GAP = 0.075, 0.25, 0.05, 0.02  # m
COLOURS = {
    "cube": (0.9, 0.2, 0.2),
    "cylinder": (0.2, 0.4, 0.9),
    "triangular_prism": (0.9, 0.8, 0.1),
    "star": (0.6, 0.2, 0.8),
    "moon": (0.1, 0.7, 0.4),
}


def triangle(side: float, yaw: float = 0.0) -> np.ndarray:
    """Vertices (3, 2) of an equilateral triangle centred on its centroid [m]."""
    r = side / np.sqrt(3)
    a = yaw + np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    return r * np.column_stack([np.cos(a), np.sin(a)])


def prism_vertices(polygon: np.ndarray) -> list[float]:
    """A convex polygon extruded to the shapes' height: flat mesh vertex list."""
    top = np.column_stack([polygon, np.full(len(polygon), HALF_H)])
    bottom = np.column_stack([polygon, np.full(len(polygon), -HALF_H)])
    return np.vstack([top, bottom]).ravel().tolist()


MOON_BOX_HALF = (0.006, 0.009)  # m, radial x tangential


def moon_boxes() -> list[tuple[np.ndarray, float]]:
    """(centre xy, yaw) of the crescent's 5 boxes on a 0.018 m arc, centred on their bounding box."""
    angles = np.deg2rad([-80.0, -40.0, 0.0, 40.0, 80.0])
    centres = [0.018 * np.array([np.cos(a), np.sin(a)]) for a in angles]
    corners = np.vstack([box_corners(c, a, MOON_BOX_HALF) for c, a in zip(centres, angles, strict=True)])
    middle = (corners.max(0) + corners.min(0)) / 2
    return [(c - middle, float(a)) for c, a in zip(centres, angles, strict=True)]


def box_corners(centre: np.ndarray, yaw: float, half: tuple[float, float]) -> np.ndarray:
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    return centre + (rot @ (np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * half).T).T


def footprint_half(shape: str) -> np.ndarray:
    """Half extents (x, y) of a shape's footprint in its own frame [m]."""
    if shape in ("cube", "cylinder"):
        return np.array([0.022, 0.022])
    if shape == "triangular_prism":
        points = triangle(0.048)
    elif shape == "star":
        points = np.vstack([triangle(0.042, np.pi / 2), triangle(0.042, -np.pi / 2)])
    else:
        points = np.vstack([box_corners(c, a, MOON_BOX_HALF) for c, a in moon_boxes()])
    return (points.max(0) - points.min(0)) / 2


def plate_boxes(holes: list[tuple[float, float, float, float]], half: float) -> list[tuple[float, ...]]:
    """Boxes (x0, x1, y0, y1) that tile the square [-half, half]^2 except the rectangular holes."""
    ys = sorted({-half, half, *[h[2] for h in holes], *[h[3] for h in holes]})
    out = []
    for y0, y1 in zip(ys[:-1], ys[1:], strict=False):
        cuts = sorted((h[0], h[1]) for h in holes if h[2] < (y0 + y1) / 2 < h[3])
        x = -half
        for x0, x1 in [*cuts, (half, half)]:
            if x0 > x:
                out.append((x, x0, y0, y1))
            x = max(x, x1)
    return out


# Grasps close on parallel flat faces (a wedge squeezed at release would kick the shape away):
# the star across one of its six arms (0.0195 m out, fingers across the arm), the moon across
# the middle of its arc (fingers along its x), the others at their centre (fingers along y).
GRASP_POINT = {"star": (0.0195, 0.0), "moon": tuple(moon_boxes()[2][0])}  # m, grasp frame
GRASP_YAW = {"moon": np.pi / 2}  # rad, hand yaw relative to the grasp frame
# Yaw symmetry of the grasp (rad): grasp frames this far apart are the same grasp (0: any).
GRASP_SYMMETRY = {"cube": np.pi / 2, "cylinder": 0.0, "triangular_prism": np.pi, "star": np.pi / 3, "moon": 2 * np.pi}


class PlaceShapeInShapeSorter(Task):
    name = "place_shape_in_shape_sorter"
    num_variations = 5
    rlbench_keyframes = 5.0
    # The moon's is its hole's (a half turn): the crescent itself has none, and its grasp is read
    # from its plain frame, which a policy keeps for every body; the half turn lets a policy turn
    # the held moon to its hole by the shorter way, as the demo does.
    yaw_symmetries = {"cube": np.pi / 2, "cylinder": 0.0, "triangular_prism": np.pi, "star": np.pi / 3, "moon": np.pi}
    graspable = SHAPES
    root_x = (0.26, 0.30)
    root_y = (0.02, 0.06)
    root_yaw = (-np.pi / 12, np.pi / 12)

    def build(self, spec: mujoco.MjSpec, root: mujoco.MjsBody) -> None:
        self._build_sorter(root)
        tri = triangle(0.048)
        spec.add_mesh(name="triangle_mesh", uservert=prism_vertices(tri - (tri.max(0) + tri.min(0)) / 2))
        spec.add_mesh(name="star_a", uservert=prism_vertices(triangle(0.042, np.pi / 2)))
        spec.add_mesh(name="star_b", uservert=prism_vertices(triangle(0.042, -np.pi / 2)))
        for i, shape in enumerate(SHAPES):
            body = spec.worldbody.add_body(name=shape, pos=[0.4, -0.4 + 0.1 * i, TABLE_Z + HALF_H])
            body.add_freejoint(name=f"{shape}_free")
            pieces: list[dict] = []
            box, mesh = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_MESH
            if shape == "cube":
                pieces.append({"type": box, "size": [0.022, 0.022, HALF_H]})
            elif shape == "cylinder":
                pieces.append({"type": mujoco.mjtGeom.mjGEOM_CYLINDER, "size": [0.022, HALF_H, 0]})
            elif shape == "triangular_prism":
                pieces.append({"type": mesh, "meshname": "triangle_mesh"})
            elif shape == "star":
                pieces += [{"type": mesh, "meshname": "star_a"}, {"type": mesh, "meshname": "star_b"}]
            else:
                for (x, y), yaw in moon_boxes():
                    quat = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
                    pieces.append({"type": box, "size": [*MOON_BOX_HALF, HALF_H], "pos": [x, y, 0], "quat": quat})
            for j, piece in enumerate(pieces):
                g = body.add_geom(name=f"{shape}_geom{j}", mass=SHAPE_MASS / len(pieces), **piece)
                g.rgba = [*COLOURS[shape], 1]
                # Stiff contacts that win the mix (priority): the fingers slam shut at about 2 m/s
                # and would otherwise sink ~4 mm into a shape and catch its slanted edges.
                g.priority, g.solref = 1, [SHAPE_TIMECONST, 1.0]
                g.contype, g.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

    def _build_sorter(self, root: mujoco.MjsBody) -> None:
        sorter = root.add_body(name="sorter", pos=[*SORTER_CENTRE, 0.0])
        colour = [0.55, 0.45, 0.35, 1]

        def box(name: str, x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> None:
            g = sorter.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                pos=[sum(x) / 2, sum(y) / 2, sum(z) / 2],
                size=[(x[1] - x[0]) / 2, (y[1] - y[0]) / 2, (z[1] - z[0]) / 2],
                rgba=colour,
            )
            g.contype, g.conaffinity = panda.ENV_CONTYPE, panda.ENV_CONAFFINITY

        h, top = SORTER_HALF, SORTER_HEIGHT - WALL
        box("wall_x0", (-h, -h + WALL), (-h, h), (0, top))
        box("wall_x1", (h - WALL, h), (-h, h), (0, top))
        box("wall_y0", (-h + WALL, h - WALL), (-h, -h + WALL), (0, top))
        box("wall_y1", (-h + WALL, h - WALL), (h - WALL, h), (0, top))
        holes = []
        for shape in SHAPES:
            cx, cy = HOLE_CENTRE[shape]
            hx, hy = footprint_half(shape) + CLEARANCE
            holes.append((cx - hx, cx + hx, cy - hy, cy + hy))
        for k, (x0, x1, y0, y1) in enumerate(plate_boxes(holes, h)):
            box(f"plate{k}", (x0, x1), (y0, y1), (top, SORTER_HEIGHT))
        sorter.add_site(
            name="sorter_inside",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0, 0, 0.03],
            size=[h - WALL, h - WALL, 0.03],
            rgba=[0, 1, 0, 0.1],
            group=4,
        )

    def describe(self, variation: int) -> str:
        return f"put the {SHAPES[variation].replace('_', ' ')} in the shape sorter"

    def init_episode(self, sim: PandaSim, variation: int, rng: np.random.Generator) -> None:
        self.shape = SHAPES[variation]
        while True:  # sequential rejection sampling, restarted on a dead end
            points: list[np.ndarray] = []
            for _ in range(1000):
                p = np.array([rng.uniform(*AREA_X), rng.uniform(*AREA_Y)])
                if all(np.linalg.norm(p - q) >= MIN_DISTANCE for q in points):
                    points.append(p)
                    if len(points) == len(SHAPES):
                        break
            if len(points) == len(SHAPES):
                break
        for shape, p in zip(SHAPES, points, strict=True):
            self.place_free(sim, shape, (p[0], p[1], HALF_H), rng.uniform(-np.pi, np.pi))

    # ------------------------------------------------------------------ demo
    def _hand_yaw(self, sim: PandaSim) -> float:
        rot = sim.data.site_xmat[self.scene.robot.tcp_site].reshape(3, 3)
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    @staticmethod
    def _near(yaw: float, reference: float, symmetry: float) -> float:
        return reference if symmetry == 0.0 else near_yaw(yaw, reference, symmetry)

    def _drop_pose(self, sim: PandaSim, hover: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose that holds the shape over its hole, aligned, ``hover`` m above the drop point."""
        site = self.scene.robot.tcp_site
        tcp, rot = sim.data.site_xpos[site], sim.data.site_xmat[site].reshape(3, 3)
        offset = rot.T @ (self.body_pos(sim, self.shape) - tcp)  # shape centre in the hand frame
        relative = self.body_yaw(sim, self.shape) - self._hand_yaw(sim)
        quat = top_down_quat(self._near(self.root_yaw_rad - relative, self._hand_yaw(sim), HOLE_SYMMETRY[self.shape]))
        hole = np.add(SORTER_CENTRE, HOLE_CENTRE[self.shape])
        centre = self.to_world((*hole, SORTER_HEIGHT + DROP_GAP + HALF_H + hover))
        return centre - wxyz_to_mat(xyzw_to_wxyz(quat)) @ offset, quat

    def waypoints(self, sim: PandaSim) -> list[Waypoint]:
        def grasp_yaw() -> float:
            yaw = self.body_yaw(sim, self.shape) + GRASP_YAW.get(self.shape, 0.0)
            return self._near(yaw, self._hand_yaw(sim), GRASP_SYMMETRY[self.shape])

        def grasp_point(hand_yaw: float) -> np.ndarray:
            frame = hand_yaw - GRASP_YAW.get(self.shape, 0.0)
            x, y = GRASP_POINT.get(self.shape, (0.0, 0.0))
            offset = [x * np.cos(frame) - y * np.sin(frame), x * np.sin(frame) + y * np.cos(frame), 0.0]
            return self.body_pos(sim, self.shape) + offset

        def above(h: float = ABOVE) -> tuple[np.ndarray, np.ndarray]:
            yaw = grasp_yaw()
            return grasp_point(yaw) + [0, 0, h], top_down_quat(yaw)

        def grasp() -> tuple[np.ndarray, np.ndarray]:
            yaw = self._hand_yaw(sim)
            return grasp_point(yaw), top_down_quat(yaw)

        def lift() -> tuple[np.ndarray, np.ndarray]:
            pos = sim.data.site_xpos[self.scene.robot.tcp_site].copy()
            pos[2] = max(pos[2] + ABOVE, TABLE_Z + CARRY_H)
            return pos, top_down_quat(self._hand_yaw(sim))

        return [
            Waypoint("above_shape", above, gripper=1.0),
            Waypoint("grasp_shape", grasp, gripper=0.0, linear=True, ignore_collisions=True),
            Waypoint("lift_shape", lift, ignore_collisions=True),
            Waypoint("above_hole", lambda: self._drop_pose(sim, DROP_HOVER)),
            Waypoint("drop_point", lambda: self._drop_pose(sim, 0.0), gripper=1.0, ignore_collisions=True),
        ]

    def success(self, sim: PandaSim) -> bool:
        return self.inside_site(sim, "sorter_inside", self.body_pos(sim, self.shape))

    def state_bodies(self) -> list[str]:
        return [*SHAPES, "sorter"]
