"""Bad input gives TypeError/ValueError naming the argument; odd-but-valid arrays just work."""

from __future__ import annotations

import re

import numpy as np
import pytest

import elasticwarp as ew

if not hasattr(ew, "ElasticField"):
    pytest.skip("the elasticwarp core extension is not built", allow_module_level=True)

HEIGHT, WIDTH = 24, 32


@pytest.fixture
def field():
    return ew.ElasticField.sample(HEIGHT, WIDTH, alpha=300.0, sigma=10.0, seed=11)


@pytest.fixture
def image():
    return np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)


def assert_clean_error(call, kind, match):
    """``call`` raises ``kind`` mentioning ``match`` (a regex) as a whole word, so a message
    that names a longer or another argument fails; never pyo3's PanicException (a
    BaseException that pytest.raises(Exception) would not even catch)."""
    with pytest.raises(kind, match=match) as info:
        call()
    assert re.search(rf"(?<!\w)(?:{match})(?!\w)", str(info.value)), (match, str(info.value))
    assert type(info.value).__name__ != "PanicException"
    assert isinstance(info.value, Exception)


IMAGE_CASES = [
    (np.zeros((HEIGHT,), np.uint8), ValueError, "image"),
    (np.zeros((HEIGHT, WIDTH, 3, 1), np.uint8), ValueError, "image"),
    (np.zeros((HEIGHT, WIDTH), bool), TypeError, "image"),
    (np.zeros((HEIGHT, WIDTH), np.int64), TypeError, "image"),
    (np.zeros((HEIGHT, WIDTH), np.complex64), TypeError, "image"),
    (np.zeros((HEIGHT, WIDTH), object), TypeError, "image"),
    (np.zeros((HEIGHT, WIDTH + 1, 3), np.uint8), ValueError, "image"),
    (np.zeros((0, WIDTH, 3), np.uint8), ValueError, "image"),
    ("not an array", TypeError, "image"),
]


@pytest.mark.parametrize(("bad", "kind", "name"), IMAGE_CASES)
def test_warp_image_rejects_bad_images(field, bad, kind, name):
    assert_clean_error(lambda: field.warp_image(bad), kind, name)


@pytest.mark.parametrize(
    ("bad", "kind"),
    [
        (np.zeros((HEIGHT,), np.uint8), ValueError),
        (np.zeros((HEIGHT, WIDTH), bool), TypeError),
        (np.zeros((HEIGHT, WIDTH), np.int64), TypeError),
        (np.zeros((HEIGHT, WIDTH), np.complex128), TypeError),
        (np.zeros((0, 0, 3), np.uint8), ValueError),
        (np.zeros((HEIGHT, 0), np.float32), ValueError),
    ],
)
def test_warp_rejects_bad_images(bad, kind):
    assert_clean_error(lambda: ew.warp(bad, seed=0), kind, "image")


@pytest.mark.parametrize("border", ["wrap", "", "CONSTANT ", None])
def test_unknown_border(field, image, border):
    kind = TypeError if border is None else ValueError
    assert_clean_error(lambda: field.warp_image(image, border=border), kind, "border")
    assert_clean_error(lambda: ew.warp(image, seed=0, border=border), kind, "border")


@pytest.mark.parametrize("method", ["fast", "", "Exact"])
def test_unknown_method(field, method):
    assert_clean_error(
        lambda: field.warp_landmarks(np.zeros((1, 2)), method=method), ValueError, "method"
    )
    assert_clean_error(
        lambda: ew.warp(np.zeros((8, 8), np.uint8), np.zeros((1, 2)), seed=0, method=method),
        ValueError,
        "method",
    )


@pytest.mark.parametrize(
    "landmarks", [np.zeros((3,)), np.zeros((3, 3)), np.zeros((2, 2, 2)), np.zeros((1, 1))]
)
def test_landmarks_must_be_k_by_2(field, landmarks):
    assert_clean_error(lambda: field.warp_landmarks(landmarks), ValueError, "landmarks")


def test_landmarks_wrong_dtype_and_visible_shape(field):
    assert_clean_error(
        lambda: field.warp_landmarks(np.zeros((2, 2), complex)), TypeError, "landmarks"
    )
    assert_clean_error(
        lambda: field.warp_landmarks(np.zeros((2, 2)), visible=[True]), ValueError, "visible"
    )


@pytest.mark.parametrize("n_candidates", [0, -1, 2**40, 2**70])
def test_bad_n_candidates(field, n_candidates):
    assert_clean_error(
        lambda: field.warp_landmarks(np.zeros((1, 2)), method="paper", n_candidates=n_candidates),
        (ValueError, OverflowError),
        "n_candidates",
    )


@pytest.mark.parametrize("max_residual", [float("nan"), -1.0])
def test_bad_max_residual(field, max_residual):
    assert_clean_error(
        lambda: field.warp_landmarks(np.zeros((1, 2)), max_residual=max_residual),
        ValueError,
        "max_residual",
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"alpha": float("nan")}, "alpha"),
        ({"alpha": float("inf")}, "alpha"),
        ({"sigma": float("nan")}, "sigma"),
        ({"sigma": 0.0}, "sigma"),
        ({"sigma": -2.0}, "sigma"),
        ({"sigma": float("inf")}, "sigma"),
        ({"n_points": -1}, "n_points"),
        ({"seed": -1}, "seed"),
    ],
)
def test_bad_sampling_parameters(kwargs, name):
    assert_clean_error(lambda: ew.ElasticField.sample(10, 10, **kwargs), ValueError, name)
    image = np.zeros((10, 10), np.uint8)
    assert_clean_error(lambda: ew.warp(image, **kwargs), ValueError, name)


@pytest.mark.parametrize(("height", "width"), [(0, 10), (10, 0), (-1, 5)])
def test_bad_field_size(height, width):
    assert_clean_error(
        lambda: ew.ElasticField.sample(height, width, seed=0),
        (ValueError, OverflowError),
        "height|width",
    )


def test_from_impulses_bad_shapes():
    assert_clean_error(
        lambda: ew.ElasticField.from_impulses(
            10, 10, np.zeros((2, 3)), np.zeros((2, 2)), alpha=1, sigma=1
        ),
        ValueError,
        "points",
    )
    assert_clean_error(
        lambda: ew.ElasticField.from_impulses(
            10, 10, np.zeros((2, 2)), np.zeros((3, 2)), alpha=1, sigma=1
        ),
        ValueError,
        "values",
    )
    assert_clean_error(
        lambda: ew.ElasticField.from_impulses(
            10, 10, [[1.0, np.nan]], [[1.0, 1.0]], alpha=1, sigma=1
        ),
        ValueError,
        "points",
    )


def test_from_arrays_bad_fields():
    dx = np.zeros((5, 6), np.float32)
    assert_clean_error(
        lambda: ew.ElasticField.from_arrays(dx, np.zeros((6, 5), "f4")), ValueError, "dy"
    )
    assert_clean_error(lambda: ew.ElasticField.from_arrays(dx[0], dx[0]), ValueError, "dx")
    assert_clean_error(lambda: ew.ElasticField.from_arrays(dx[:0], dx[:0]), ValueError, "dx")
    assert_clean_error(lambda: ew.ElasticField.from_arrays(dx.astype(complex), dx), TypeError, "dx")
    bad = dx.copy()
    bad[2, 3] = np.nan
    assert_clean_error(lambda: ew.ElasticField.from_arrays(bad, dx), ValueError, "dx")


def test_image_shape_must_match_field(field):
    other = np.zeros((HEIGHT + 1, WIDTH, 3), np.uint8)
    assert_clean_error(lambda: field.warp_image(other), ValueError, "image")


def test_bad_fill(field, image):
    assert_clean_error(lambda: field.warp_image(image, fill=float("nan")), ValueError, "fill")
    assert_clean_error(lambda: field.warp_image(image, fill="red"), TypeError, "fill")


@pytest.mark.parametrize(
    ("fill", "kind", "message"),
    [
        (float("nan"), ValueError, "fill must be finite, got nan"),
        (np.array(np.nan), ValueError, "fill must be finite, got nan"),
        ([0, np.nan, 0], ValueError, "fill must be finite, got nan"),
        ("red", TypeError, "fill must be a real number, got 'red'"),
        ([True], TypeError, "fill must be a real number, got True"),
        (
            np.zeros((2, 2)),
            ValueError,
            "fill must be a number or a 1-D sequence, got array of shape (2, 2)",
        ),
        ([1, 2], ValueError, "fill must be one number or 3 (one per channel), got [1, 2]"),
    ],
)
def test_bad_fill_messages(field, image, fill, kind, message):
    """Every path of the fill check names ``fill`` first and says what was wrong."""
    assert_clean_error(lambda: field.warp_image(image, fill=fill), kind, "^" + re.escape(message))


@pytest.mark.parametrize(
    ("argument", "value", "kind"),
    [("alpha", -1.0, ValueError), ("sigma", 0.0, ValueError), ("n_points", -1, ValueError),
     ("p", 1.5, ValueError), ("border", "bogus", ValueError), ("method", "magic", ValueError)],
)  # fmt: skip
def test_bad_adapter_settings_name_the_argument(argument, value, kind):
    from elasticwarp.torchvision import ElasticWarp

    assert_clean_error(lambda: ElasticWarp(**{argument: value}), kind, f"^{argument}")


def test_from_impulses_bad_alpha_and_sigma():
    points = values = np.zeros((1, 2))
    for options, message in (({"alpha": -1, "sigma": 1}, "^alpha must be >= 0, got -1$"),
                             ({"alpha": 1, "sigma": 0}, "^sigma must be > 0, got 0$")):  # fmt: skip
        assert_clean_error(
            lambda o=options: ew.ElasticField.from_impulses(10, 10, points, values, **o),
            ValueError,
            message,
        )


def test_numbers_in_messages_are_ints_as_they_are_and_huge_ones_like_g():
    sample = ew.ElasticField.sample
    assert_clean_error(
        lambda: ew.set_num_threads(-1), ValueError, r"^n must be in \[1, 1024\], got -1$"
    )
    assert_clean_error(
        lambda: sample(10, 10, alpha=1.0, sigma=1.0, seed=-(10**25)), ValueError, "got -1e[+]25$"
    )


def test_values_are_shown_up_to_80_characters():
    """A repr of 80 characters is shown whole, a longer one cut to 77 and "..."."""
    whole, cut = "x" * 78, "x" * 79  # reprs of 80 and 81 characters
    assert_clean_error(lambda: ew.set_num_threads(whole), TypeError, f"got {whole!r}$")
    assert_clean_error(lambda: ew.set_num_threads(cut), TypeError, rf"got {repr(cut)[:77]}\.\.\.$")


def test_too_much_impulse_work_and_bad_warp_sides_are_named():
    assert_clean_error(
        lambda: ew.ElasticField.sample(8192, 8192, alpha=1.0, sigma=1.0, n_points=2**20, seed=0),
        ValueError,
        "^n_points: 1048576 impulses on 8192 x 8192 pixels are 70368744177664 impulse-pixel",
    )
    assert_clean_error(lambda: ew.Warp(10, 0), ValueError, "^width must be in")
    assert_clean_error(lambda: ew.Warp(0, 10), ValueError, "^height must be in")


def test_rotate_fill_of_a_grey_image_is_one_number():
    grey = np.zeros((8, 8), np.uint8)
    assert_clean_error(
        lambda: ew.rotate(grey, angle_deg=3.0, border="constant", fill=[1, 2]),
        ValueError,
        r"^fill must be one number or 1 \(one per channel\)",
    )


def test_bad_thread_count():
    assert_clean_error(lambda: ew.set_num_threads(-1), ValueError, "n")


def test_bad_rotate_arguments(image):
    assert_clean_error(lambda: ew.rotate(image, angle_deg=float("nan")), ValueError, "angle_deg")
    assert_clean_error(
        lambda: ew.rotate(image, angle_deg=10.0, border="bogus"), ValueError, "border"
    )
    assert_clean_error(
        lambda: ew.rotate(image, np.zeros((3, 3)), angle_deg=10.0), ValueError, "landmarks"
    )
    assert_clean_error(
        lambda: ew.rotate(image, bbox=np.zeros(3), angle_deg=10.0), ValueError, "bbox"
    )
    assert_clean_error(lambda: ew.rotate(image.astype(bool), angle_deg=1.0), TypeError, "image")


# ---------------------------------------------------------------- odd but valid input arrays


def layouts(array):
    """Non-contiguous, negatively strided and read-only versions of ``array`` (same values)."""
    wide = np.zeros((array.shape[0] * 2, array.shape[1] * 3) + array.shape[2:], array.dtype)
    wide[::2, ::3] = array
    fortran = np.asfortranarray(array)
    flipped = np.ascontiguousarray(array[::-1])[::-1]
    readonly = array.copy()
    readonly.setflags(write=False)
    return {"sliced": wide[::2, ::3], "fortran": fortran, "negative": flipped, "readonly": readonly}


@pytest.mark.parametrize("layout", ["sliced", "fortran", "negative", "readonly"])
def test_odd_layouts_give_the_contiguous_result(field, image, layout):
    expected = field.warp_image(image, border="reflect")
    odd = layouts(image)[layout]
    before = odd.copy()
    np.testing.assert_array_equal(field.warp_image(odd, border="reflect"), expected)
    np.testing.assert_array_equal(odd, before)

    landmarks = np.array([[3.5, 4.0], [20.0, 10.25], [31.0, 23.0]])
    for method in ("exact", "paper"):
        expected_lm = field.warp_landmarks(landmarks, method=method)
        odd_lm = layouts(landmarks)[layout]
        got = field.warp_landmarks(odd_lm, method=method)
        np.testing.assert_array_equal(got[0], expected_lm[0])
        np.testing.assert_array_equal(got[1], expected_lm[1])

    dx, dy = field.dx, field.dy
    rebuilt = ew.ElasticField.from_arrays(layouts(dx)[layout], layouts(dy)[layout])
    np.testing.assert_array_equal(rebuilt.dx, dx)
    np.testing.assert_array_equal(rebuilt.warp_image(image), field.warp_image(image))

    result = ew.warp(odd, landmarks, seed=5)
    reference = ew.warp(image, landmarks, seed=5)
    np.testing.assert_array_equal(result.image, reference.image)
    np.testing.assert_array_equal(result.landmarks, reference.landmarks)


def test_transposed_image_is_a_valid_image():
    rng = np.random.default_rng(2)
    base = rng.integers(0, 256, (WIDTH, HEIGHT, 3), dtype=np.uint8)
    transposed = base.transpose(1, 0, 2)  # (HEIGHT, WIDTH, 3) view with swapped strides
    field = ew.ElasticField.sample(HEIGHT, WIDTH, seed=3)
    np.testing.assert_array_equal(
        field.warp_image(transposed), field.warp_image(np.ascontiguousarray(transposed))
    )


def test_inputs_are_never_modified(field, image):
    landmarks = np.array([[1.0, 2.0], [np.nan, 3.0]])
    visible = np.array([True, False])
    copies = [a.copy() for a in (image, landmarks, visible)]
    ew.warp(image, landmarks, visible, seed=1)
    field.warp_image(image)
    field.warp_landmarks(landmarks, visible, method="paper")
    ew.rotate(image, landmarks, np.array([2.0, 2.0, 20.0, 20.0]), angle_deg=33.0)
    for array, copy in zip((image, landmarks, visible), copies, strict=True):
        np.testing.assert_array_equal(array, copy)


def test_outputs_are_fresh_writable_arrays(field, image):
    out = field.warp_image(image)
    assert out.flags.writeable and out.flags.c_contiguous
    assert not np.shares_memory(out, image)
    assert field.dx.dtype == np.float32


def test_edge_values_that_are_valid_pass_the_checks():
    # alpha 0 (no warp), a one-pixel-wide output given as a 1-D array, 0/1 integer flags.
    still = ew.ElasticField.sample(8, 9, n_points=2, alpha=0.0, sigma=2.0, seed=0)
    assert not still.dx.any() and not still.dy.any()
    assert ew.Warp(6, 4).affine(np.eye(2, 3), out_shape=np.array([5, 1])).shape == (5, 1)
    _, visible = still.warp_landmarks([[1.0, 1.0], [2.0, 2.0]], np.array([1, 0]))
    assert visible.tolist() == [True, False]
    with pytest.raises(TypeError, match="visible must be bool"):
        still.warp_landmarks([[1.0, 1.0], [2.0, 2.0]], np.array([1, 2]))


def test_messages_name_the_argument_and_shorten_long_values():
    warp = ew.Warp(6, 4)
    with pytest.raises(TypeError, match="expand must be a bool, got 'yes'"):
        warp.rotate(10.0, expand="yes")
    with pytest.raises(ValueError, match=r"center must be a pair \(x, y\), got \[0, 1, 2"):
        warp.rotate(10.0, center=list(range(3)))
    with pytest.raises(ValueError, match="center") as error:
        warp.rotate(10.0, center=list(range(100)))
    described = str(error.value).split("got ", 1)[1]
    assert len(described) == 80 and described.endswith("...")
