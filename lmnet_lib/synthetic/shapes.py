"""Procedural ShapeNet-style shapes: chairs, sofas, tables, airplanes, lamps, benches, monitors.

The course cannot ship ShapeNet, so it builds its own stand-in: each category is
a family of triangle meshes assembled from simple parts (boxes, cylinders,
convex hulls), with

- discrete *styles* (a chair has armrests or not; four legs, a swivel base or
  a sled base; a solid, slatted, hollow or floor-length back) and
- continuous *sizes* (seat width, back height, ...) and
- one colour per part (``mesh.visual.face_colors``).

``sample_attributes(category, seed)`` draws styles, sizes and colours with
``np.random.default_rng(seed)``; ``build_mesh(category, attributes)`` is a pure
function of the attributes, so a lesson can change one attribute and rebuild;
``make_shape(category, seed)`` does both and returns a ``Shape``.

Two shape spaces (``VARIETIES``): ``"standard"``, the course's (every dataset
before the ``varied`` preset; its shapes never change), and ``"varied"``, a
richer one for the study of whether the data's variety decides which latent
loss wins: each size range 1.5 times as wide (``VARIED_WIDENING``), one more
part style in four categories (``VARIED_STYLES``), and a continuous warp of the
whole shape (``WARPS``: a stretch along each axis, a taper, a lean and a twist
with height), so that shapes rarely have near twins.

Canonical frame (like ShapeNet's): Y is up, the bounding box is centred at the
origin and scaled so that its diagonal is 1 (the ShapeNetCore normalisation, so
every side is shorter than 1). Every object faces +X: a chair's or sofa's seat
front and the open side of its armrests point to +X, the back rest is at -X;
an airplane's nose and a monitor's screen face +X too, a bent lamp leans to +X.
With the 3D-R2N2 camera (``lmnet_lib.synthetic.render``),
C = d (cos(el) cos(az), sin(el), cos(el) sin(az)), azimuth 0 looks at the front
and azimuth 180 puts the camera on the -X side, looking at the back: the
paper's phi_o = 180 degrees for chairs.

The ambiguity that the paper's diversity loss is about is built in. A chair
(or sofa) whose back is ``"to_floor"`` (a solid panel slightly wider than the
seat from the floor to the top; every sofa back is like that) hides
everything in front of it when seen from behind: the armrests (within the
back's width and below its top) and the base. So two chairs that differ only
in ``arms`` or ``base`` give the same image from azimuth 180 -- the same RGBA
pixels, not only the same silhouette -- but clearly different images from the
front and different 3D shapes (tests/test_shapes.py: at most 0.2 % of the
back-view pixels differ, at all four corners of the 3D-R2N2 elevation and
distance ranges). Two rules make that hold in pixels: the hiding back reaches
``HIDE_MARGIN`` beyond the hidden parts, so no face of theirs is coplanar with
one of the back's and shows through it (z-fighting); and a sofa's arms are low
enough and its back high enough that the highest, nearest 3D-R2N2 camera does
not see the arms' front ends over the back. Sofa armrests lie inside the front
silhouette but show by colour. Open armrests also hide behind a chair's
``"solid"`` back (seat to top). A quarter of the sampled chairs have a
``"to_floor"`` back, another quarter a ``"solid"`` one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

from lmnet_lib.data import SHAPENET_CATEGORIES

# The categories we build (7 of the 3D-R2N2 13), in generation order, with their ShapeNet synset ids.
CATEGORIES = {
    name: SHAPENET_CATEGORIES[name] for name in ("chair", "sofa", "table", "airplane", "lamp", "bench", "monitor")
}

# How far (metres) a back that hides parts from behind reaches beyond them:
# hidden parts are inset, so no face of theirs is coplanar with the back's
# faces and none shows through it in a rendering (z-fighting).
HIDE_MARGIN = 0.01

# Colours the parts are drawn from (RGB, 0-255), distinct enough to tell parts apart,
# and each at least 4.5:1 in contrast with the black background the renderings are
# composited onto (data.BACKGROUND; ``contrast_ratio``, WCAG 2.1's ratio). The
# renderer's shading darkens a face to as little as a third of its colour, so a
# dark part (a black leg, say) would vanish into the background, for the network too.
PALETTE = (
    (176, 106, 54),  # walnut
    (222, 184, 135),  # beech
    (30, 150, 150),  # teal
    (200, 200, 205),  # light grey
    (125, 135, 150),  # slate
    (215, 60, 55),  # red
    (70, 125, 205),  # blue
    (70, 150, 90),  # green
    (230, 190, 60),  # mustard
    (160, 100, 180),  # plum
    (240, 240, 235),  # off-white
    (225, 120, 35),  # orange
)
MIN_CONTRAST = 4.5

VARIETIES = ("standard", "varied")
# The varied space: every size range widened by a quarter of its width on each side (1.5 times as wide; a length
# keeps at least half its standard minimum), ...
VARIED_WIDENING = 0.25
# ... one more style in four categories (appended: the standard options keep their meaning) ...
VARIED_STYLES = {
    "chair": {"base": ("splayed",)},  # four legs leaning outwards
    "sofa": {"legs": ("tall_legs",)},
    "table": {"base": ("splayed",)},
    "lamp": {"shade": ("dome",)},
}
# ... and a warp of the whole shape before it is normalised, uniform over these ranges (``warp_mesh``).
WARPS = {
    "stretch_x": (-0.25, 0.25),  # log of the scale along x (0.78 to 1.28 times)
    "stretch_y": (-0.25, 0.25),
    "stretch_z": (-0.25, 0.25),
    "taper": (-0.3, 0.3),  # x and z scale by 1 + taper * (height - 1/2), height in [0, 1] over the shape
    "lean": (-0.15, 0.15),  # x shifts by lean * height * the shape's height (a shear towards the front or back)
    "twist": (-0.4, 0.4),  # radians about the vertical axis, times the height
}


def relative_luminance(rgb) -> float:
    """WCAG 2.1 relative luminance of an sRGB colour (0-255 ints): 0 for black, 1 for white."""
    channels = np.asarray(rgb, dtype=np.float64) / 255.0
    linear = np.where(channels <= 0.04045, channels / 12.92, ((channels + 0.055) / 1.055) ** 2.4)
    return float(linear @ (0.2126, 0.7152, 0.0722))


def contrast_ratio(a, b) -> float:
    """WCAG 2.1 contrast ratio of two sRGB colours, from 1 (the same) to 21 (black on white)."""
    lighter, darker = sorted((relative_luminance(a), relative_luminance(b)), reverse=True)
    return (lighter + 0.05) / (darker + 0.05)


@dataclass
class Shape:
    """One procedural model: what ``make_shape`` returns."""

    category: str  # e.g. "chair"
    synset: str  # e.g. "03001627"
    seed: int  # the seed the attributes were drawn with
    attributes: dict  # styles (str), sizes (float), colours ((r, g, b) ints)
    mesh: trimesh.Trimesh  # canonical frame, per-face colours


@dataclass(frozen=True)
class _Spec:
    styles: dict  # name -> tuple of allowed values
    sizes: dict  # name -> (low, high) sampling range, before normalisation (metres for furniture)
    colors: tuple  # part names; attribute "<part>_color"
    build: Callable  # attributes -> list of parts


# ---------------------------------------------------------------------------
# Part primitives. Every part is a closed triangle mesh with one colour.
# ---------------------------------------------------------------------------


def _box(lo, hi) -> trimesh.Trimesh:
    """Axis-aligned box from corner lo (3,) to corner hi (3,)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    transform = trimesh.transformations.translation_matrix((lo + hi) / 2)
    return trimesh.creation.box(extents=hi - lo, transform=transform)


def _rod(p0, p1, radius, sections=12) -> trimesh.Trimesh:
    """Cylinder of the given radius from point p0 to point p1."""
    return trimesh.creation.cylinder(radius=radius, segment=[p0, p1], sections=sections)


def _hull(points) -> trimesh.Trimesh:
    """Convex hull of a few points: wings, fins, lamp shades, a cone nose."""
    return trimesh.convex.convex_hull(np.asarray(points, float))


def _slab(outline, axis, thickness) -> trimesh.Trimesh:
    """A flat convex plate: the outline points (K, 3) thickened along one axis (0, 1, 2)."""
    outline = np.asarray(outline, float)
    offset = np.zeros(3)
    offset[axis] = thickness / 2
    return _hull(np.concatenate([outline - offset, outline + offset]))


def _ring(centre, radius_y, radius_z, sections=16) -> np.ndarray:
    """Points (sections, 3) on an ellipse in the plane x = centre[0]."""
    t = 2 * np.pi * np.arange(sections) / sections
    c = np.asarray(centre, float)
    return np.stack([np.full(sections, c[0]), c[1] + radius_y * np.cos(t), c[2] + radius_z * np.sin(t)], axis=1)


def _ring_y(centre, radius, sections=16) -> np.ndarray:
    """Points (sections, 3) on a horizontal circle at height centre[1]."""
    t = 2 * np.pi * np.arange(sections) / sections
    c = np.asarray(centre, float)
    return np.stack([c[0] + radius * np.cos(t), np.full(sections, c[1]), c[2] + radius * np.sin(t)], axis=1)


def _mirror_z(parts: list) -> list:
    """The parts and their mirror images across the plane z = 0 (left/right)."""
    mirrored = []
    for mesh, colour in parts:
        m = mesh.copy()
        m.apply_transform(np.diag([1.0, 1.0, -1.0, 1.0]))  # trimesh keeps the faces outward
        mirrored.append((m, colour))
    return parts + mirrored


# ---------------------------------------------------------------------------
# Categories. Lengths in metres; x: back (-) to front (+), y: up, z: side.
# ---------------------------------------------------------------------------


def _chair(a: dict) -> list:
    w, d = a["seat_width"], a["seat_depth"]
    h, t = a["seat_height"], a["seat_thickness"]
    leg = a["leg_thickness"]
    bt = a["back_thickness"]
    top = h + a["back_height"]
    arm_y = h + a["arm_height"]
    seat_c, back_c, leg_c, arm_c = a["seat_color"], a["back_color"], a["leg_color"], a["arm_color"]
    parts = [(_box((-d / 2, h - t, -w / 2), (d / 2, h, w / 2)), seat_c)]

    # Base: what holds the seat up.
    if a["base"] == "four_legs":
        for x in (-d / 2 + leg / 2, d / 2 - leg / 2):
            for z in (-w / 2 + leg / 2, w / 2 - leg / 2):
                parts.append((_box((x - leg / 2, 0, z - leg / 2), (x + leg / 2, h - t, z + leg / 2)), leg_c))
    elif a["base"] == "swivel":
        foot = 0.05  # height of the star's spokes
        parts.append((_rod((0, foot, 0), (0, h - t, 0), 1.2 * leg), leg_c))
        reach = 0.5 * min(w, d) - leg  # keep the star inside the seat's footprint
        for k in range(5):
            angle = 2 * np.pi * k / 5
            end = (reach * np.cos(angle), foot, reach * np.sin(angle))
            parts.append((_rod((0, foot, 0), end, 0.6 * leg, sections=8), leg_c))
            parts.append((_rod((end[0], 0.0, end[2]), (end[0], foot, end[2]), 0.8 * leg, sections=8), leg_c))
    elif a["base"] == "splayed":  # varied space only: round legs from under the seat out to the floor
        for x in (-d / 2 + 1.5 * leg, d / 2 - 1.5 * leg):
            for z in (-w / 2 + 1.5 * leg, w / 2 - 1.5 * leg):
                foot = (x + np.sign(x) * 0.12 * h, 0.0, z + np.sign(z) * 0.12 * h)
                parts.append((_rod(foot, (x, h - t, z), leg / 2, sections=8), leg_c))
    elif a["base"] == "sled":
        for z in (-w / 2 + leg / 2, w / 2 - leg / 2):
            parts.append((_box((-d / 2, 0, z - leg / 2), (d / 2, leg, z + leg / 2)), leg_c))
            for x in (-d / 2 + leg / 2, d / 2 - leg / 2):
                parts.append((_box((x - leg / 2, leg, z - leg / 2), (x + leg / 2, h - t, z + leg / 2)), leg_c))

    # Back rest, at the -X edge of the seat.
    x0, x1 = -d / 2, -d / 2 + bt
    if a["back"] == "solid":
        # Seat to top, HIDE_MARGIN behind and beside the seat: hides open arms.
        parts.append((_box((x0 - HIDE_MARGIN, h, -w / 2 - HIDE_MARGIN), (x1, top, w / 2 + HIDE_MARGIN)), back_c))
    elif a["back"] == "to_floor":
        # A panel from the floor to the top, HIDE_MARGIN wider than the seat and
        # behind its rear face: from behind it hides the base and the armrests.
        # Without the margin the seat's and the legs' rear faces would be
        # coplanar with the panel's and show through it (z-fighting).
        parts.append((_box((x0 - HIDE_MARGIN, 0, -w / 2 - HIDE_MARGIN), (x1, top, w / 2 + HIDE_MARGIN)), back_c))
    else:
        post = max(leg, 0.03)
        for z in (-w / 2 + post / 2, w / 2 - post / 2):
            parts.append((_box((x0, h, z - post / 2), (x1, top, z + post / 2)), back_c))
        rail = 0.06
        parts.append((_box((x0, top - rail, -w / 2), (x1, top, w / 2)), back_c))
        if a["back"] == "slatted":
            inner = w - 2 * post
            for k in range(4):
                z = -inner / 2 + inner * (k + 0.5) / 4
                parts.append((_box((x0 + bt * 0.2, h, z - 0.015), (x1 - bt * 0.2, top - rail, z + 0.015)), back_c))
        else:  # hollow: a frame with a lower rail
            parts.append((_box((x0, h + 0.05, -w / 2), (x1, h + 0.05 + rail, w / 2)), back_c))

    # Armrests, within the seat's width and below the top of the back.
    arm = a["arm_width"]
    if a["arms"] == "open":
        for z in (-w / 2 + arm / 2, w / 2 - arm / 2):
            parts.append((_box((x1, arm_y - 0.03, z - arm / 2), (d / 2, arm_y, z + arm / 2)), arm_c))
            parts.append((_box((d / 2 - 0.06, h, z - 0.015), (d / 2 - 0.03, arm_y - 0.03, z + 0.015)), arm_c))
    elif a["arms"] == "panel":
        for z in (-w / 2 + arm / 2, w / 2 - arm / 2):
            parts.append((_box((x1, 0, z - arm / 2), (d / 2, arm_y, z + arm / 2)), arm_c))
    return parts


def _sofa(a: dict) -> list:
    w, d = a["width"], a["depth"]
    h = a["seat_height"]
    top = h + a["back_height"]
    arm_y = h + a["arm_height"]
    aw, bt = a["arm_width"], a["back_thickness"]
    frame_c, cushion_c, leg_c = a["frame_color"], a["cushion_color"], a["leg_color"]
    parts = []
    floor = 0.0
    if a["legs"] in ("short_legs", "tall_legs"):  # tall_legs: the varied space only
        floor = 0.08 if a["legs"] == "short_legs" else 0.2
        for x in (-d / 2 + 0.04, d / 2 - 0.04):
            for z in (-w / 2 + 0.04, w / 2 - 0.04):
                parts.append((_rod((x, 0, z), (x, floor, z), 0.025, sections=8), leg_c))
    # The back: one block from the base to the top, HIDE_MARGIN wider than the
    # seat and the arms so that no face of theirs is coplanar with its sides.
    parts.append((_box((-d / 2, floor, -w / 2 - HIDE_MARGIN), (-d / 2 + bt, top, w / 2 + HIDE_MARGIN)), frame_c))
    inner = w / 2 - (aw if a["arms"] != "none" else 0.0)
    # Seat base and cushions between the arms.
    cushion = 0.12
    parts.append((_box((-d / 2 + bt, floor, -inner), (d / 2, h - cushion, inner)), frame_c))
    n = {"one": 1, "two": 2, "three": 3}[a["seats"]]
    gap = 0.01
    for k in range(n):
        z0 = -inner + 2 * inner * k / n
        z1 = -inner + 2 * inner * (k + 1) / n
        parts.append((_box((-d / 2 + bt, h - cushion, z0 + gap), (d / 2, h, z1 - gap)), cushion_c))
    if a["arms"] != "none":
        for z0, z1 in ((-w / 2, -inner), (inner, w / 2)):
            parts.append((_box((-d / 2 + bt, floor, z0), (d / 2, arm_y, z1)), frame_c))
            if a["arms"] == "rolled":
                r = (z1 - z0) / 2
                parts.append(
                    (
                        _rod(
                            (-d / 2 + bt, arm_y - r / 2, (z0 + z1) / 2), (d / 2, arm_y - r / 2, (z0 + z1) / 2), r * 0.9
                        ),
                        frame_c,
                    )
                )
    return parts


def _table(a: dict) -> list:
    length, depth = a["length"], a["depth"]
    h, t, leg = a["height"], a["top_thickness"], a["leg_thickness"]
    top_c, leg_c = a["top_color"], a["leg_color"]
    if a["top"] == "rectangular":
        top = _box((-depth / 2, h - t, -length / 2), (depth / 2, h, length / 2))
    else:  # round (elliptical when length != depth)
        top = _hull(np.concatenate([_ring_y((0, h - t, 0), 1.0, 24), _ring_y((0, h, 0), 1.0, 24)]))
        top.apply_scale((depth / 2, 1.0, length / 2))  # x and z only: y stays in [h - t, h]
    parts = [(top, top_c)]
    if a["top"] == "rectangular":  # legs near the corners
        lx, lz = depth / 2 - 0.06 - leg / 2, length / 2 - 0.06 - leg / 2
    else:  # legs well inside the ellipse: (0.6, 0.6) of the half axes
        lx, lz = 0.6 * depth / 2, 0.6 * length / 2
    if a["base"] == "four_legs":
        for x in (-lx, lx):
            for z in (-lz, lz):
                parts.append((_box((x - leg / 2, 0, z - leg / 2), (x + leg / 2, h - t, z + leg / 2)), leg_c))
    elif a["base"] == "pedestal":
        parts.append((_rod((0, 0.03, 0), (0, h - t, 0), 1.5 * leg), leg_c))
        parts.append((_rod((0, 0, 0), (0, 0.03, 0), 0.3 * min(length, depth)), leg_c))
    elif a["base"] == "splayed":  # varied space only: round legs leaning outwards
        for x in (-lx, lx):
            for z in (-lz, lz):
                foot = (x + np.sign(x) * 0.1 * h, 0.0, z + np.sign(z) * 0.1 * h)
                parts.append((_rod(foot, (x, h - t, z), leg / 2, sections=8), leg_c))
    elif a["base"] == "trestle":
        for z in (-lz, lz):
            parts.append((_box((-lx, 0, z - leg / 2), (lx, leg, z + leg / 2)), leg_c))
            parts.append((_box((-leg, leg, z - leg / 2), (leg, h - t, z + leg / 2)), leg_c))
        parts.append((_box((-leg / 2, 0.3 * h, -lz), (leg / 2, 0.3 * h + leg, lz)), leg_c))
    if a["apron"] == "apron":
        ay = h - t - 0.08
        parts.append((_box((-lx, ay, -lz), (lx, h - t, lz)), top_c))
    return parts


def _airplane(a: dict) -> list:
    length, r = a["fuselage_length"], a["fuselage_radius"]
    span, chord = a["wingspan"], a["wing_chord"]
    body_c, wing_c, tail_c = a["body_color"], a["wing_color"], a["tail_color"]
    nose, tail = length / 2, -length / 2
    body = _hull(
        np.concatenate(
            [
                _ring((tail + 0.25 * length, 0, 0), r, r),
                _ring((nose - 0.15 * length, 0, 0), r, r),
                _ring((tail, 0.3 * r, 0), 0.4 * r, 0.4 * r, 8),
                [(nose, -0.2 * r, 0)],
            ]
        )
    )
    parts = [(body, body_c)]
    # Wing planform (x, z) corners of one half, root at z = 0.
    xw = a["wing_position"] * length
    thick = 0.25 * r
    sweep = {"straight": 0.0, "swept": 0.35, "delta": 0.0}[a["wing"]]
    root_chord = 3.0 * chord if a["wing"] == "delta" else chord
    tip_chord = 0.15 * chord if a["wing"] == "delta" else 0.45 * chord
    root_front = xw + root_chord / 2
    tip_front = root_front - sweep * span / 2 - (root_chord - tip_chord) * (0.9 if a["wing"] == "delta" else 0.3)
    planform = [
        (root_front, 0.0),
        (root_front - root_chord, 0.0),
        (tip_front, span / 2),
        (tip_front - tip_chord, span / 2),
    ]
    y_wing = -0.3 * r
    wing = _slab([(x, y_wing, z) for x, z in planform], axis=1, thickness=thick)
    parts += _mirror_z([(wing, wing_c)])
    # Engines under the wings.
    n_engines = {"none": 0, "two": 1, "four": 2}[a["engines"]]
    for k in range(n_engines):
        zf = (0.3 + 0.25 * k) * span / 2
        xf = root_front + (tip_front - root_front) * (zf / (span / 2)) - 0.2 * root_chord
        er = 0.55 * r
        parts += _mirror_z(
            [
                (
                    _rod((xf + 0.1 * length, y_wing - 1.3 * er, zf), (xf - 0.05 * length, y_wing - 1.3 * er, zf), er),
                    body_c,
                )
            ]
        )
    # Tail: fin(s) (outline in x, y) and stabilisers (outline in x, z).
    fin_h = 2.5 * r
    fin = [
        (tail + 0.12 * length, 0.5 * r),
        (tail, 0.5 * r),
        (tail - 0.02 * length, fin_h),
        (tail + 0.04 * length, fin_h),
    ]
    if a["tail"] == "twin":
        for z in (-0.6 * r, 0.6 * r):
            parts.append((_slab([(x, y, z) for x, y in fin], axis=2, thickness=0.01), tail_c))
        stab_y = 0.3 * r
    else:
        parts.append((_slab([(x, y, 0.0) for x, y in fin], axis=2, thickness=0.01), tail_c))
        stab_y = fin_h if a["tail"] == "t_tail" else 0.3 * r
    stab_span = 0.35 * span
    stab = [
        (tail + 0.1 * length, 0.0),
        (tail - 0.02 * length, 0.0),
        (tail + 0.02 * length, stab_span / 2),
        (tail - 0.03 * length, stab_span / 2),
    ]
    parts += _mirror_z([(_slab([(x, stab_y, z) for x, z in stab], axis=1, thickness=0.01), tail_c)])
    return parts


def _lamp(a: dict) -> list:
    height, base_r = a["height"], a["base_radius"]
    shade_r, shade_h, stem_r = a["shade_radius"], a["shade_height"], a["stem_radius"]
    base_c, stem_c, shade_c = a["base_color"], a["stem_color"], a["shade_color"]
    base_h = 0.03
    if a["base"] == "round":
        base = _rod((0, 0, 0), (0, base_h, 0), base_r, sections=24)
    else:
        base = _box((-base_r, 0, -base_r), (base_r, base_h, base_r))
    parts = [(base, base_c)]
    top = height - shade_h  # where the shade starts
    if a["stem"] == "straight":
        parts.append((_rod((0, base_h, 0), (0, top, 0), stem_r), stem_c))
        shade_centre = np.array([0.0, top, 0.0])
    else:  # bent: up, then leaning forward (+X)
        knee = (0.0, 0.55 * top, 0.0)
        tip = (0.35 * top, top, 0.0)
        parts.append((_rod((0, base_h, 0), knee, stem_r), stem_c))
        parts.append((_rod(knee, tip, stem_r), stem_c))
        shade_centre = np.array(tip)
    if a["shade"] == "dome":  # varied space only: a half ellipsoid, open side down
        angles = np.linspace(0, np.pi / 2, 5)[:-1]
        rings = [_ring_y(shade_centre + (0, shade_h * np.sin(t), 0), shade_r * np.cos(t), 20) for t in angles]
        rings.append([shade_centre + (0, shade_h, 0)])
    else:
        lower, upper = {"cone": (1.0, 0.45), "cylinder": (1.0, 1.0), "flared": (0.6, 1.0)}[a["shade"]]
        rings = [
            _ring_y(shade_centre, lower * shade_r, 20),
            _ring_y(shade_centre + (0, shade_h, 0), upper * shade_r, 20),
        ]
    parts.append((_hull(np.concatenate(rings)), shade_c))
    return parts


def _bench(a: dict) -> list:
    length, d = a["length"], a["depth"]
    h, t, leg = a["seat_height"], a["seat_thickness"], a["leg_thickness"]
    seat_c, leg_c = a["seat_color"], a["leg_color"]
    parts = []
    if a["seat"] == "slatted":
        for k in range(4):
            x0 = -d / 2 + d * k / 4
            parts.append((_box((x0 + 0.005, h - t, -length / 2), (x0 + d / 4 - 0.005, h, length / 2)), seat_c))
    else:
        parts.append((_box((-d / 2, h - t, -length / 2), (d / 2, h, length / 2)), seat_c))
    ends = (-length / 2 + 0.05, length / 2 - 0.05 - leg)
    if a["legs"] == "four_legs":
        for x in (-d / 2 + 0.03, d / 2 - 0.03 - leg):
            for z in ends:
                parts.append((_box((x, 0, z), (x + leg, h - t, z + leg)), leg_c))
    else:  # panel: a solid end panel at each end
        for z in ends:
            parts.append((_box((-d / 2 + 0.02, 0, z), (d / 2 - 0.02, h - t, z + leg)), leg_c))
    if a["back"] != "none":
        top = h + a["back_height"]
        posts = (-length / 2 + 0.05, length / 2 - 0.05 - leg)
        for z in posts:
            parts.append((_box((-d / 2, h, z), (-d / 2 + leg, top, z + leg)), leg_c))
        if a["back"] == "solid":
            parts.append(
                (_box((-d / 2, h + 0.08, -length / 2 + 0.05), (-d / 2 + 0.03, top, length / 2 - 0.05)), seat_c)
            )
        else:  # two horizontal rails
            for y in (h + 0.12, top - 0.08):
                parts.append(
                    (_box((-d / 2, y, -length / 2 + 0.05), (-d / 2 + 0.03, y + 0.07, length / 2 - 0.05)), seat_c)
                )
    return parts


def _monitor(a: dict) -> list:
    w, sh = a["screen_width"], a["screen_width"] / a["aspect"]
    depth, lift = a["screen_depth"], a["stand_height"]
    screen_c, stand_c = a["screen_color"], a["stand_color"]
    base_h = 0.015
    y0 = base_h + lift
    parts = [(_box((-depth / 2, y0, -w / 2), (depth / 2, y0 + sh, w / 2)), screen_c)]
    if a["stand"] == "pedestal":
        parts.append((_box((-depth / 2 - 0.04, base_h, -0.03), (-depth / 2, y0 + sh / 2, 0.03)), stand_c))
    else:  # v_stand: two slanted legs meeting behind the screen
        apex = (-depth / 2 - 0.02, y0 + sh / 3, 0.0)
        for z in (-0.1 * w, 0.1 * w):
            parts.append((_rod((-0.06, base_h, z), apex, 0.012, sections=8), stand_c))
    if a["base"] == "round":
        parts.append((_rod((-0.04, 0, 0), (-0.04, base_h, 0), 0.12, sections=24), stand_c))
    else:
        parts.append((_box((-0.15, 0, -0.12), (0.05, base_h, 0.12)), stand_c))
    return parts


_SPECS = {
    "chair": _Spec(
        styles={
            "back": ("solid", "slatted", "hollow", "to_floor"),
            "arms": ("none", "open", "panel"),
            "base": ("four_legs", "swivel", "sled"),
        },
        sizes={
            "seat_width": (0.42, 0.55),
            "seat_depth": (0.40, 0.52),
            "seat_height": (0.40, 0.48),
            "seat_thickness": (0.03, 0.08),
            "back_height": (0.35, 0.55),
            "back_thickness": (0.025, 0.06),
            "leg_thickness": (0.025, 0.05),
            "arm_height": (0.16, 0.24),
            "arm_width": (0.04, 0.10),
        },
        colors=("seat", "back", "leg", "arm"),
        build=_chair,
    ),
    "sofa": _Spec(
        styles={"arms": ("none", "box", "rolled"), "legs": ("plinth", "short_legs"), "seats": ("one", "two", "three")},
        sizes={
            "width": (1.5, 2.2),
            "depth": (0.8, 1.0),
            "seat_height": (0.40, 0.48),
            "back_height": (0.45, 0.60),
            "arm_height": (0.10, 0.16),
            "arm_width": (0.12, 0.22),
            "back_thickness": (0.15, 0.25),
        },
        colors=("frame", "cushion", "leg"),
        build=_sofa,
    ),
    "table": _Spec(
        styles={
            "top": ("rectangular", "round"),
            "base": ("four_legs", "pedestal", "trestle"),
            "apron": ("none", "apron"),
        },
        sizes={
            "length": (0.8, 1.8),
            "depth": (0.6, 1.0),
            "height": (0.68, 0.78),
            "top_thickness": (0.025, 0.06),
            "leg_thickness": (0.04, 0.08),
        },
        colors=("top", "leg"),
        build=_table,
    ),
    "airplane": _Spec(
        styles={
            "wing": ("straight", "swept", "delta"),
            "tail": ("conventional", "t_tail", "twin"),
            "engines": ("none", "two", "four"),
        },
        sizes={
            "fuselage_length": (0.9, 1.1),
            "fuselage_radius": (0.04, 0.07),
            "wingspan": (0.7, 1.2),
            "wing_chord": (0.12, 0.22),
            "wing_position": (-0.1, 0.1),
        },
        colors=("body", "wing", "tail"),
        build=_airplane,
    ),
    "lamp": _Spec(
        styles={"base": ("round", "square"), "stem": ("straight", "bent"), "shade": ("cone", "cylinder", "flared")},
        sizes={
            "height": (0.4, 0.7),
            "base_radius": (0.08, 0.15),
            "shade_radius": (0.1, 0.2),
            "shade_height": (0.1, 0.2),
            "stem_radius": (0.008, 0.015),
        },
        colors=("base", "stem", "shade"),
        build=_lamp,
    ),
    "bench": _Spec(
        styles={"seat": ("solid", "slatted"), "legs": ("four_legs", "panel"), "back": ("none", "solid", "rails")},
        sizes={
            "length": (1.0, 1.8),
            "depth": (0.35, 0.55),
            "seat_height": (0.40, 0.48),
            "seat_thickness": (0.03, 0.06),
            "back_height": (0.30, 0.45),
            "leg_thickness": (0.04, 0.07),
        },
        colors=("seat", "leg"),
        build=_bench,
    ),
    "monitor": _Spec(
        styles={"stand": ("pedestal", "v_stand"), "base": ("round", "rectangular")},
        sizes={
            "screen_width": (0.45, 0.7),
            "aspect": (1.3, 1.9),
            "screen_depth": (0.02, 0.06),
            "stand_height": (0.05, 0.15),
        },
        colors=("screen", "stand"),
        build=_monitor,
    ),
}


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def _spec(category) -> _Spec:
    if category not in _SPECS:
        raise ValueError(f"category: unknown category {category!r}; expected one of {list(CATEGORIES)}")
    return _SPECS[category]


def _check_variety(variety: str) -> str:
    if variety not in VARIETIES:
        raise ValueError(f"variety: expected one of {list(VARIETIES)}, got {variety!r}")
    return variety


def _styles(category: str, variety: str) -> dict:
    """{style: its options} of a category in a shape space (the varied one appends ``VARIED_STYLES``)."""
    styles = dict(_spec(category).styles)
    if _check_variety(variety) == "varied":
        for name, extra in VARIED_STYLES.get(category, {}).items():
            styles[name] = styles[name] + extra
    return styles


def _sizes(category: str, variety: str) -> dict:
    """{size: (low, high)} of a category in a shape space (the varied one widens each by ``VARIED_WIDENING``)."""
    sizes = dict(_spec(category).sizes)
    if _check_variety(variety) == "varied":
        for name, (low, high) in sizes.items():
            margin = VARIED_WIDENING * (high - low)
            sizes[name] = (low - margin if low < 0 else max(low - margin, low / 2), high + margin)
    return sizes


def attribute_names(category: str, variety: str = "standard") -> dict:
    """The attributes of a category: {"styles": {name: options}, "sizes": {name: (low, high)}, "colors": [names]},
    and for the varied space "warps": {name: (low, high)} (``WARPS``)."""
    spec = _spec(category)
    names = {
        "styles": _styles(category, variety),
        "sizes": _sizes(category, variety),
        "colors": [f"{p}_color" for p in spec.colors],
    }
    if variety == "varied":
        names["warps"] = dict(WARPS)
    return names


def sample_attributes(category: str, seed: int, variety: str = "standard") -> dict:
    """Draw the styles, sizes and part colours of one model with default_rng(seed).

    Styles are uniform over their options, sizes uniform over their range,
    colours uniform over PALETTE. Returns a plain dict (JSON-friendly values:
    str, float, tuple of 3 ints). variety: "standard" (the course's shapes,
    unchanged since the first dataset) or "varied" (wider sizes, more styles,
    and the ``WARPS`` drawn last).
    """
    names = attribute_names(category, variety)
    # The varied space draws from its own stream: its sizes are not the standard shape's of the same seed, rescaled.
    rng = np.random.default_rng(seed if variety == "standard" else [seed, VARIETIES.index(variety)])
    attributes = {}
    for name, options in names["styles"].items():
        attributes[name] = options[int(rng.integers(len(options)))]
    for name, (low, high) in names["sizes"].items():
        attributes[name] = float(rng.uniform(low, high))
    for name in names["colors"]:
        attributes[name] = PALETTE[int(rng.integers(len(PALETTE)))]
    for name, (low, high) in names.get("warps", {}).items():
        attributes[name] = float(rng.uniform(low, high))
    return attributes


def _check_attributes(category: str, spec: _Spec, attributes) -> dict:
    if not isinstance(attributes, dict):
        raise ValueError(f"attributes: expected a dict, got {type(attributes).__name__}")
    colors = [f"{p}_color" for p in spec.colors]
    expected = list(spec.styles) + list(spec.sizes) + colors
    warps = [k for k in WARPS if k in attributes]
    if warps:  # the varied space: all of its warps or none
        expected += list(WARPS)
    missing = [k for k in expected if k not in attributes]
    unknown = [k for k in attributes if k not in expected]
    if missing or unknown:
        raise ValueError(f"attributes of {category!r}: missing {missing}, unknown {unknown}; expected keys {expected}")
    checked = {}
    for name, options in _styles(category, "varied").items():
        if attributes[name] not in options:
            raise ValueError(
                f"attributes[{name!r}] of {category!r}: unknown style {attributes[name]!r}; "
                f"expected one of {list(options)}"
            )
        checked[name] = attributes[name]
    for name, (low, high) in spec.sizes.items():
        value = attributes[name]
        signed = low < 0  # a position (e.g. of the wings along the body), not a length
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        if not ok or not np.isfinite(value) or (value <= 0 and not signed):
            kind = "a finite number" if signed else "a finite positive number"
            raise ValueError(
                f"attributes[{name!r}] of {category!r}: expected {kind} (sampled from [{low}, {high}]), got {value!r}"
            )
        checked[name] = float(value)
    for name in colors:
        value = attributes[name]
        try:
            rgb = tuple(int(c) for c in value)
        except (TypeError, ValueError):
            rgb = ()
        if len(rgb) != 3 or any(c < 0 or c > 255 for c in rgb) or any(int(c) != c for c in value):
            raise ValueError(f"attributes[{name!r}] of {category!r}: expected 3 integers in [0, 255], got {value!r}")
        checked[name] = rgb
    for name in WARPS if warps else ():
        value = attributes[name]
        ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
        if not ok or not np.isfinite(value):
            raise ValueError(f"attributes[{name!r}] of {category!r}: expected a finite number, got {value!r}")
        checked[name] = float(value)
    return checked


def warp_mesh(mesh: trimesh.Trimesh, warps: dict) -> trimesh.Trimesh:
    """The varied space's warp of a whole shape (in place; returned): stretch each axis by exp(stretch_*), then,
    with h in [0, 1] the height over the shape, scale x and z by 1 + taper (h - 1/2), shift x by lean h H (H: the
    shape's height) and turn x, z about the vertical by twist h radians. A smooth map, so parts stay closed."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * np.exp(
        [warps["stretch_x"], warps["stretch_y"], warps["stretch_z"]]
    )
    low, high = vertices[:, 1].min(), vertices[:, 1].max()
    h = (vertices[:, 1] - low) / max(high - low, 1e-12)
    x, z = vertices[:, 0] * (1 + warps["taper"] * (h - 0.5)), vertices[:, 2] * (1 + warps["taper"] * (h - 0.5))
    x = x + warps["lean"] * h * (high - low)
    angle = warps["twist"] * h
    vertices[:, 0], vertices[:, 2] = x * np.cos(angle) - z * np.sin(angle), x * np.sin(angle) + z * np.cos(angle)
    mesh.vertices = vertices
    return mesh


def _assemble(parts: list) -> trimesh.Trimesh:
    """Concatenate coloured parts into one mesh with per-face colours."""
    vertices, faces, colours, offset = [], [], [], 0
    for mesh, rgb in parts:
        vertices.append(np.asarray(mesh.vertices, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        colours.append(np.tile([*rgb, 255], (len(mesh.faces), 1)))
        offset += len(mesh.vertices)
    return trimesh.Trimesh(
        np.concatenate(vertices),
        np.concatenate(faces),
        face_colors=np.concatenate(colours).astype(np.uint8),
        process=False,
    )


def normalize_diagonal(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Centre the bounding box at the origin and scale its diagonal to 1 (in place; returned)."""
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2)
    mesh.apply_scale(1.0 / np.linalg.norm(hi - lo))
    return mesh


def build_mesh(category: str, attributes: dict) -> trimesh.Trimesh:
    """The mesh of a category for given attributes (deterministic).

    attributes: the dict ``sample_attributes`` returns, possibly edited (every
    key required, sizes finite and positive, styles from ``attribute_names``).
    Returns a trimesh.Trimesh in the canonical frame (Y up, facing +X, bbox
    centred, diagonal 1) with per-face colours in ``mesh.visual.face_colors``.
    """
    spec = _spec(category)
    checked = _check_attributes(category, spec, attributes)
    mesh = _assemble(spec.build(checked))
    if "twist" in checked:  # the varied space
        mesh = warp_mesh(mesh, checked)
    return normalize_diagonal(mesh)


def face_parts(category: str, attributes: dict) -> tuple:
    """The mesh of ``build_mesh`` and the part every face belongs to.

    Returns (mesh, parts): parts is an (F,) array of part names ("seat",
    "back", "leg", "arm", ...: the category's colour attributes without
    "_color"). Two parts may share a colour, so the parts are found by
    building the same geometry once more with one code colour per part.
    """
    spec = _spec(category)
    coded = dict(attributes, **{f"{part}_color": (i, 0, 0) for i, part in enumerate(spec.colors)})
    mesh = build_mesh(category, coded)
    names = np.asarray(spec.colors)[np.asarray(mesh.visual.face_colors)[:, 0]]
    return build_mesh(category, attributes), names


def make_shape(category: str, seed: int, variety: str = "standard") -> Shape:
    """Sample attributes with ``seed`` (in the ``variety`` shape space) and build the mesh: one procedural model."""
    attributes = sample_attributes(category, seed, variety)
    return Shape(
        category=category,
        synset=CATEGORIES[category],
        seed=seed,
        attributes=attributes,
        mesh=build_mesh(category, attributes),
    )
