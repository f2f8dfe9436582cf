"""Tests for lmnet_lib.synthetic.shapes: procedural meshes, seeds, validation, and the built-in ambiguity."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lmnet_lib.geometry import sample_surface
from lmnet_lib.synthetic import shapes
from lmnet_lib.synthetic.render import Renderer, silhouette

SEEDS = (0, 1, 2, 3)


@pytest.fixture(scope="module")
def renderer():
    with Renderer(size=137) as r:
        yield r


def iou(a, b) -> float:
    a, b = silhouette(a), silhouette(b)
    return float((a & b).sum() / (a | b).sum())


def test_categories_have_their_shapenet_synsets():
    required = {
        "chair": "03001627",
        "sofa": "04256520",
        "table": "04379243",
        "airplane": "02691156",
        "lamp": "03636649",
    }
    for name, synset in required.items():
        assert shapes.CATEGORIES[name] == synset
    assert len(shapes.CATEGORIES) >= 6
    assert list(shapes.CATEGORIES)[0] == "chair"  # ordered: chair first


@pytest.mark.parametrize("category", list(shapes.CATEGORIES))
def test_meshes_are_valid_small_and_normalised(category):
    for seed in SEEDS:
        shape = shapes.make_shape(category, seed)
        mesh = shape.mesh
        assert shape.category == category and shape.synset == shapes.CATEGORIES[category] and shape.seed == seed
        assert np.isfinite(mesh.vertices).all()
        assert (mesh.area_faces > 0).all(), "degenerate faces"
        assert 12 <= len(mesh.faces) <= 5000
        lo, hi = mesh.bounds
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(hi - lo), 1.0, rtol=1e-12)
        colours = np.asarray(mesh.visual.face_colors)
        assert colours.shape == (len(mesh.faces), 4) and colours.dtype == np.uint8
        assert (colours[:, 3] == 255).all()
        part_colours = {tuple(v) for k, v in shape.attributes.items() if k.endswith("_color")}
        assert {tuple(c) for c in colours[:, :3]} <= part_colours


@pytest.mark.parametrize("category", list(shapes.CATEGORIES))
def test_same_seed_same_mesh_other_seed_other_mesh(category):
    a, b = shapes.make_shape(category, 7), shapes.make_shape(category, 7)
    assert a.attributes == b.attributes
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
    np.testing.assert_array_equal(a.mesh.visual.face_colors, b.mesh.visual.face_colors)
    others = [shapes.sample_attributes(category, s) for s in (8, 9, 10)]
    assert all(o != a.attributes for o in others)


def test_build_mesh_is_a_function_of_the_attributes():
    attributes = shapes.sample_attributes("chair", 3)
    first = shapes.build_mesh("chair", attributes)
    again = shapes.build_mesh("chair", dict(attributes))
    np.testing.assert_array_equal(first.vertices, again.vertices)
    # changing one attribute changes the mesh, and only as asked: a longer back
    taller = dict(attributes, back_height=attributes["back_height"] + 0.2)
    changed = shapes.build_mesh("chair", taller)
    assert first.extents[1] / first.extents[0] < changed.extents[1] / changed.extents[0]


def test_attributes_are_json_friendly():
    import json

    attributes = shapes.sample_attributes("airplane", 0)
    restored = json.loads(json.dumps(attributes))  # colours come back as lists
    np.testing.assert_array_equal(
        shapes.build_mesh("airplane", restored).vertices, shapes.build_mesh("airplane", attributes).vertices
    )


def test_bad_category_and_attributes_raise_value_errors():
    with pytest.raises(ValueError, match=r"'stool'.*chair"):
        shapes.make_shape("stool", 0)
    with pytest.raises(ValueError, match=r"'stool'.*sofa"):
        shapes.sample_attributes("stool", 0)
    good = shapes.sample_attributes("chair", 0)
    with pytest.raises(ValueError, match=r"'rocking'.*four_legs.*swivel"):
        shapes.build_mesh("chair", dict(good, base="rocking"))
    missing = dict(good)
    del missing["seat_width"]
    with pytest.raises(ValueError, match="missing.*seat_width"):
        shapes.build_mesh("chair", missing)
    with pytest.raises(ValueError, match="unknown.*wheels"):
        shapes.build_mesh("chair", dict(good, wheels=4))
    with pytest.raises(ValueError, match="seat_height"):
        shapes.build_mesh("chair", dict(good, seat_height=float("nan")))
    with pytest.raises(ValueError, match="seat_height"):
        shapes.build_mesh("chair", dict(good, seat_height=-0.1))
    with pytest.raises(ValueError, match="seat_color"):
        shapes.build_mesh("chair", dict(good, seat_color=(300, 0, 0)))
    with pytest.raises(ValueError, match="attributes"):
        shapes.build_mesh("chair", ["not", "a", "dict"])


@pytest.mark.parametrize("category", ["chair", "sofa", "bench"])
def test_seats_face_plus_x_with_the_back_at_minus_x(category):
    """The highest part (the back rest) is at -X: azimuth 180 looks at the back."""
    for seed in SEEDS:
        attributes = shapes.sample_attributes(category, seed)
        if category == "bench":
            attributes["back"] = "solid"
        mesh = shapes.build_mesh(category, attributes)
        v = np.asarray(mesh.vertices)
        top = v[v[:, 1] > v[:, 1].max() - 0.02]
        assert top[:, 0].max() < 0.0


def test_attribute_names_lists_styles_sizes_and_colours():
    names = shapes.attribute_names("chair")
    assert "to_floor" in names["styles"]["back"] and "swivel" in names["styles"]["base"]
    assert set(shapes.sample_attributes("chair", 0)) == (
        set(names["styles"]) | set(names["sizes"]) | set(names["colors"])
    )


# --- the ambiguity the diversity loss is about --------------------------------

# Two cameras at the ends of the 3D-R2N2 ranges: near and low, far and high.
CAMERAS = ((25.0, 0.65), (30.0, 0.95))


def _chair_pair(seed, attribute, a, b):
    """Two chairs with a floor-length back, identical except for one attribute."""
    attributes = shapes.sample_attributes("chair", seed)
    attributes.update(back="to_floor", arms="none", base="four_legs")
    return (
        shapes.build_mesh("chair", dict(attributes, **{attribute: a})),
        shapes.build_mesh("chair", dict(attributes, **{attribute: b})),
    )


def _chamfer(m0, m1) -> float:
    p, q = sample_surface(m0, 2048, seed=0), sample_surface(m1, 2048, seed=0)
    return float(cKDTree(q).query(p)[0].mean() + cKDTree(p).query(q)[0].mean())


@pytest.mark.parametrize("seed", [0, 1])
def test_chair_base_is_hidden_from_behind_but_visible_from_the_front(renderer, seed):
    m0, m1 = _chair_pair(seed, "base", "four_legs", "swivel")
    for elevation, ratio in CAMERAS:
        back = iou(renderer.render(m0, 180, elevation, ratio), renderer.render(m1, 180, elevation, ratio))
        front = iou(renderer.render(m0, 0, elevation, ratio), renderer.render(m1, 0, elevation, ratio))
        assert back >= 0.95, f"back view should not tell the bases apart (IoU {back:.3f})"
        assert front <= 0.9, f"front view should tell the bases apart (IoU {front:.3f})"
    assert _chamfer(m0, m1) > 0.02  # and the 3D shapes really differ


def test_chair_armrests_are_hidden_from_behind_but_visible_from_the_front(renderer):
    attributes = shapes.sample_attributes("chair", 5)
    attributes.update(back="to_floor", base="four_legs", arm_width=0.09, arm_height=0.22)
    m0 = shapes.build_mesh("chair", dict(attributes, arms="none"))
    m1 = shapes.build_mesh("chair", dict(attributes, arms="panel"))
    for elevation, ratio in CAMERAS:
        back = iou(renderer.render(m0, 180, elevation, ratio), renderer.render(m1, 180, elevation, ratio))
        front = iou(renderer.render(m0, 0, elevation, ratio), renderer.render(m1, 0, elevation, ratio))
        assert back >= 0.95 and front <= 0.9, (back, front)
    assert _chamfer(m0, m1) > 0.02


def test_sofa_arms_are_hidden_from_behind_but_seen_from_the_front(renderer):
    """Sofa arms lie inside the front silhouette too, but their colour shows."""
    attributes = shapes.sample_attributes("sofa", 0)
    attributes.update(frame_color=(180, 40, 40), cushion_color=(40, 90, 160))
    m0 = shapes.build_mesh("sofa", dict(attributes, arms="none"))
    m1 = shapes.build_mesh("sofa", dict(attributes, arms="box"))
    for elevation, ratio in CAMERAS:
        assert iou(renderer.render(m0, 180, elevation, ratio), renderer.render(m1, 180, elevation, ratio)) >= 0.95
        f0, f1 = renderer.render(m0, 0, elevation, ratio), renderer.render(m1, 0, elevation, ratio)
        changed = np.abs(f0[..., :3].astype(int) - f1[..., :3].astype(int)).max(axis=2) > 40
        assert changed.mean() > 0.02, "the front view should show the arms"
    assert _chamfer(m0, m1) > 0.01


# Pairs that differ only in an attribute advertised as hidden from behind:
# (category, attribute, value a, value b, attributes that make it hidden).
HIDDEN_PAIRS = (
    ("chair", "base", "four_legs", "swivel", {"back": "to_floor"}),
    ("chair", "arms", "none", "panel", {"back": "to_floor"}),
    ("chair", "arms", "none", "open", {"back": "to_floor"}),
    ("chair", "arms", "none", "open", {"back": "solid"}),
    ("sofa", "arms", "none", "box", {}),
    ("sofa", "arms", "none", "rolled", {}),
)
# All four corners of the 3D-R2N2 elevation x distance ranges.
ALL_CAMERAS = ((25.0, 0.65), (25.0, 0.95), (30.0, 0.65), (30.0, 0.95))


def _changed_pixels(a, b, levels=8) -> float:
    """Share of pixels whose RGBA differs by more than ``levels`` in some channel."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > levels).mean())


@pytest.mark.parametrize("case", HIDDEN_PAIRS, ids=lambda c: f"{c[0]}-{c[1]}-{c[3]}-{'-'.join(c[4].values()) or 'any'}")
def test_hidden_attributes_give_the_same_back_view_pixels(renderer, case):
    """Not only the silhouette: the RGBA pixels from behind are the same image
    (no z-fighting, nothing poking through or over the back), while the
    front views differ."""
    category, attribute, a, b, hiding = case
    for seed in (0, 1, 2):
        attributes = dict(shapes.sample_attributes(category, seed), **hiding)
        m0 = shapes.build_mesh(category, dict(attributes, **{attribute: a}))
        m1 = shapes.build_mesh(category, dict(attributes, **{attribute: b}))
        for elevation, ratio in ALL_CAMERAS:
            back = _changed_pixels(
                renderer.render(m0, 180, elevation, ratio), renderer.render(m1, 180, elevation, ratio)
            )
            front = _changed_pixels(renderer.render(m0, 0, elevation, ratio), renderer.render(m1, 0, elevation, ratio))
            assert back <= 0.002, (
                f"seed {seed}, elevation {elevation}, ratio {ratio}: {back:.2%} of back-view pixels differ"
            )
            assert front >= 0.005, (
                f"seed {seed}, elevation {elevation}, ratio {ratio}: only {front:.2%} of front-view pixels differ"
            )


@pytest.mark.parametrize("case", HIDDEN_PAIRS, ids=lambda c: f"{c[0]}-{c[1]}-{c[3]}-{'-'.join(c[4].values()) or 'any'}")
def test_near_the_back_the_hidden_attribute_starts_to_show(renderer, case):
    """ "Back" in the diversity loss is a Gaussian of width delta = 20 degrees around 180, not 180 alone.
    Within 10 degrees of the back the two shapes still give nearly the same pixels (at most 0.4 % differ);
    20 degrees off, the hidden part starts to show at the sides (measured: up to 3 % of the pixels for
    armrest panels, under 1 % for bases), yet less than from the front at any camera of the range."""
    category, attribute, a, b, hiding = case
    for seed in (0, 1):
        attributes = dict(shapes.sample_attributes(category, seed), **hiding)
        m0 = shapes.build_mesh(category, dict(attributes, **{attribute: a}))
        m1 = shapes.build_mesh(category, dict(attributes, **{attribute: b}))

        def changed(azimuth, elevation, ratio):
            return _changed_pixels(
                renderer.render(m0, azimuth, elevation, ratio), renderer.render(m1, azimuth, elevation, ratio)
            )

        front = min(changed(0, elevation, ratio) for elevation, ratio in ALL_CAMERAS)
        for elevation, ratio in ALL_CAMERAS:
            for azimuth in (170, 190):
                assert changed(azimuth, elevation, ratio) <= 0.004, (seed, azimuth, elevation, ratio)
            for azimuth in (160, 200):
                assert changed(azimuth, elevation, ratio) < min(front, 0.04), (seed, azimuth, elevation, ratio, front)


def test_contrast_ratio_follows_wcag():
    assert shapes.contrast_ratio((0, 0, 0), (255, 255, 255)) == pytest.approx(21.0)
    assert shapes.contrast_ratio((255, 255, 255), (0, 0, 0)) == pytest.approx(21.0)  # either order
    assert shapes.contrast_ratio((118, 118, 118), (118, 118, 118)) == pytest.approx(1.0)
    # WCAG's familiar pair: mid grey #767676 on white is just above 4.5:1.
    assert shapes.contrast_ratio((118, 118, 118), (255, 255, 255)) == pytest.approx(4.54, abs=0.01)


def test_every_part_colour_stands_out_from_the_background():
    from lmnet_lib.data import BACKGROUND

    ratios = {colour: shapes.contrast_ratio(colour, BACKGROUND) for colour in shapes.PALETTE}
    assert min(ratios.values()) >= shapes.MIN_CONTRAST, ratios
    assert len(set(shapes.PALETTE)) == len(shapes.PALETTE)
    # The colours of format version 1 that this rule removed fail it.
    for dark in ((30, 30, 30), (90, 60, 40), (80, 80, 90)):
        assert shapes.contrast_ratio(dark, BACKGROUND) < shapes.MIN_CONTRAST


# ---------------------------------------------------------------- the varied shape space

# sha256 over the mesh bytes (vertices, faces, face colours) and attributes of the first six models of every
# category of dataset seed 0, recorded before the varied space was added: the standard shapes never change.
STANDARD_SHAPES_SHA256 = "ca49108e450808e8027f414268ba31655538c9585c00062a2f1bad057361e44b"


def _shapes_digest(variety="standard", per_category=6) -> str:
    import hashlib
    import json

    from lmnet_lib.synthetic.shapenet import model_seed

    digest = hashlib.sha256()
    for category, synset in shapes.CATEGORIES.items():
        for index in range(per_category):
            shape = shapes.make_shape(category, model_seed(0, synset, index), variety)
            mesh = shape.mesh
            digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
            digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
            digest.update(np.asarray(mesh.visual.face_colors, dtype=np.uint8).tobytes())
            digest.update(json.dumps(shape.attributes, sort_keys=True).encode())
    return digest.hexdigest()


def test_the_standard_shapes_are_byte_identical_to_before_the_varied_space():
    assert _shapes_digest() == STANDARD_SHAPES_SHA256


def test_the_varied_space_is_wider_has_more_styles_and_warps():
    for category in shapes.CATEGORIES:
        standard, varied = shapes.attribute_names(category), shapes.attribute_names(category, "varied")
        assert "warps" not in standard and varied["warps"] == shapes.WARPS
        for name, (low, high) in standard["sizes"].items():
            v_low, v_high = varied["sizes"][name]
            assert v_low < low and v_high > high and v_high - v_low == pytest.approx(1.5 * (high - low), rel=0.34)
            assert v_low > 0 or low < 0, f"{category}.{name}: a length stays positive"
        for name, options in standard["styles"].items():
            extra = shapes.VARIED_STYLES.get(category, {}).get(name, ())
            assert varied["styles"][name] == options + extra, "the standard options keep their order"
    assert sum(len(extra) for styles in shapes.VARIED_STYLES.values() for extra in styles.values()) == 4


@pytest.mark.parametrize("category", ["chair", "sofa", "table", "lamp"])
def test_every_new_style_builds_a_valid_normalised_mesh(category):
    ((name, (style,)),) = shapes.VARIED_STYLES[category].items()
    attributes = shapes.sample_attributes(category, 3, "varied")
    attributes[name] = style
    mesh = shapes.build_mesh(category, attributes)
    lo, hi = mesh.bounds
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0) and np.allclose((lo + hi) / 2, 0, atol=1e-9)
    other = shapes.build_mesh(category, dict(attributes, **{name: shapes.attribute_names(category)["styles"][name][0]}))
    same = other.vertices.shape == mesh.vertices.shape and np.allclose(other.vertices, mesh.vertices)
    assert not same, "the new style changes the geometry"


def test_varied_shapes_are_seeded_warped_and_not_the_standard_ones():
    a = shapes.make_shape("chair", 11, "varied")
    b = shapes.make_shape("chair", 11, "varied")
    assert a.attributes == b.attributes and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert set(shapes.WARPS) <= set(a.attributes)
    for name, (low, high) in shapes.WARPS.items():
        assert low <= a.attributes[name] <= high
    standard = shapes.make_shape("chair", 11)
    # Its own random stream: the sizes are not the standard shape's of the same seed, rescaled.
    (low, high), (v_low, v_high) = (
        shapes.attribute_names("chair")["sizes"]["seat_width"],
        shapes.attribute_names("chair", "varied")["sizes"]["seat_width"],
    )
    u, v = (
        (standard.attributes["seat_width"] - low) / (high - low),
        (a.attributes["seat_width"] - v_low) / (v_high - v_low),
    )
    assert abs(u - v) > 1e-6
    # The warp moves the mesh: with it zeroed the same attributes give another shape.
    flat = dict(a.attributes, **{name: 0.0 for name in shapes.WARPS})
    assert not np.allclose(shapes.build_mesh("chair", flat).vertices, a.mesh.vertices)


def test_warps_are_all_or_nothing_and_named_in_errors():
    attributes = shapes.sample_attributes("table", 2, "varied")
    partial = {k: v for k, v in attributes.items() if k != "twist"}
    with pytest.raises(ValueError, match=r"missing \['twist'\]"):
        shapes.build_mesh("table", partial)
    with pytest.raises(ValueError, match=r"attributes\['lean'\] of 'table': expected a finite number"):
        shapes.build_mesh("table", dict(attributes, lean=float("nan")))
    with pytest.raises(ValueError, match="variety: expected one of"):
        shapes.sample_attributes("table", 2, "wild")
