"""Bad input gives TypeError/ValueError naming the argument; odd-but-valid arrays just work."""

from __future__ import annotations

import re

import numpy as np
import pytest
from refusals import assert_refusal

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


# ------------------------------------------------------ every refusal, by its exact message

_SIDE = "in [1, 2147483648]"
_SEED = "in [0, 18446744073709551615]"
_FIELD = ew.ElasticField.sample(6, 4, n_points=2, alpha=3.0, sigma=2.0, seed=7)
_WARP = ew.Warp(6, 4)
_IMG = np.zeros((6, 4, 3), np.uint8)
_PTS = np.zeros((2, 2))


def _tampered_warp(stages, input_shape=(6, 4)):
    """What unpickling a Warp with the given pickled state calls."""
    rebuild, _ = _WARP.__reduce__()
    return rebuild(input_shape, stages)


def _tampered_field_seed(seed):
    rebuild, args = _FIELD.__reduce__()
    return rebuild(*args[:-1], seed)


MESSAGE_CASES = [
    # module functions
    (lambda: ew.set_num_threads(1025), ValueError, "n must be in [1, 1024], got 1025"),
    (lambda: ew.peak_displacement(-1, 1), ValueError, "alpha must be >= 0, got -1"),
    (lambda: ew.peak_displacement(1, 0), ValueError, "sigma must be > 0, got 0"),
    (lambda: ew.peak_displacement(1e200, 1e-200), ValueError,
     "alpha/sigma: alpha=1e+200, sigma=1e-200 give a peak displacement beyond float64"),
    # ElasticField
    (lambda: ew.ElasticField(None, alpha=1.0, sigma=1.0, seed=0), TypeError,
     "ElasticField is built with ElasticField.sample / from_impulses / from_arrays"),
    (lambda: ew.ElasticField.sample(0, 4, seed=0), ValueError, f"height must be {_SIDE}, got 0"),
    (lambda: ew.ElasticField.sample(4, 0, seed=0), ValueError, f"width must be {_SIDE}, got 0"),
    (lambda: ew.ElasticField.sample(4, 4, n_points=2**20 + 1, seed=0), ValueError,
     "n_points must be in [0, 1048576], got 1048577"),
    (lambda: ew.ElasticField.sample(4, 4, n_points=True, seed=0), TypeError,
     "n_points must be an int, got True"),
    (lambda: ew.ElasticField.sample(4, 4, alpha=-2.5, seed=0), ValueError,
     "alpha must be >= 0, got -2.5"),
    (lambda: ew.ElasticField.sample(4, 4, sigma=-1, seed=0), ValueError,
     "sigma must be > 0, got -1"),
    (lambda: ew.ElasticField.sample(4, 4, seed=2**64), ValueError,
     f"seed must be {_SEED}, got 18446744073709551616"),
    (lambda: ew.ElasticField.sample(4, 4, seed=1.5), TypeError, "seed must be an int, got 1.5"),
    (lambda: ew.ElasticField.from_impulses(0, 4, _PTS, _PTS, alpha=1, sigma=1), ValueError,
     f"height must be {_SIDE}, got 0"),
    (lambda: ew.ElasticField.from_impulses(4, -1, _PTS, _PTS, alpha=1, sigma=1), ValueError,
     f"width must be {_SIDE}, got -1"),
    (lambda: ew.ElasticField.from_impulses(4, 4, np.zeros((2, 3)), _PTS, alpha=1, sigma=1),
     ValueError, "points must have shape (K, 2), got (2, 3)"),
    (lambda: ew.ElasticField.from_impulses(4, 4, [[0, 0], [np.nan, 1]], _PTS, alpha=1, sigma=1),
     ValueError, "points must be finite"),
    (lambda: ew.ElasticField.from_impulses(4, 4, _PTS, [[0, 0], [0, np.inf]], alpha=1, sigma=1),
     ValueError, "values must be finite"),
    (lambda: ew.ElasticField.from_impulses(4, 4, _PTS, np.zeros((3, 2)), alpha=1, sigma=1),
     ValueError, "values must have one row per point (2), got 3"),
    (lambda: ew.ElasticField.from_impulses(4, 4, np.zeros((2**20 + 1, 2)),
                                           np.zeros((2**20 + 1, 2)), alpha=1, sigma=1),
     ValueError, "points: at most 1048576 impulses, got 1048577"),
    (lambda: ew.ElasticField.from_impulses(2048, 2048, np.zeros((1025, 2)), np.zeros((1025, 2)),
                                           alpha=1, sigma=1),
     ValueError, "points: 1025 impulses on 2048 x 2048 pixels are 4299161600 impulse-pixel "
     "terms, over the limit MAX_IMPULSE_WORK = 4294967296"),
    (lambda: ew.ElasticField.from_arrays(np.zeros((2, 3)), np.zeros((3, 2))), ValueError,
     "dy must have the shape of dx (2, 3), got (3, 2)"),
    (lambda: ew.ElasticField.from_arrays(np.zeros(3), np.zeros((3, 2))), ValueError,
     "dx must be a non-empty 2-D (H, W) array, got shape (3,)"),
    (lambda: ew.ElasticField.from_arrays(np.zeros((2, 2)), np.zeros((2, 2), complex)), TypeError,
     "dy must hold real numbers, got dtype complex128"),
    (lambda: ew.ElasticField.from_arrays(np.zeros((2, 2)), np.full((2, 2), 1e39)), ValueError,
     "dy must be finite (in float32)"),
    (lambda: _FIELD.warp_image(np.zeros((6, 5), np.uint8)), ValueError,
     "image shape (6, 5) does not match the field's (H, W) = (6, 4)"),
    (lambda: _FIELD.warp_image(_IMG, border=None), TypeError,
     "border must be a str, one of 'constant', 'replicate', 'reflect', got None"),
    (lambda: _FIELD.warp_image(_IMG, border="wrap"), ValueError,
     "border must be one of 'constant', 'replicate', 'reflect', got 'wrap'"),
    (lambda: _FIELD.warp_landmarks(np.zeros(2)), ValueError,
     "landmarks must have shape (K, 2), got (2,)"),
    (lambda: _FIELD.warp_landmarks(_PTS, [True]), ValueError,
     "visible must have shape (2,) like its points, got (1,)"),
    (lambda: _FIELD.warp_landmarks(_PTS, [[True], [True, False]]), ValueError,
     "visible must be a rectangular array: "),
    (lambda: _FIELD.warp_landmarks(_PTS, np.array([0.0, 1.0])), TypeError,
     "visible must be bool (or 0/1 integers), got dtype float64"),
    (lambda: _FIELD.warp_landmarks(_PTS, method="Paper"), ValueError,
     "method must be one of 'exact', 'paper', got 'Paper'"),
    (lambda: _FIELD.warp_landmarks(_PTS, n_candidates=0), ValueError,
     "n_candidates must be in [1, 16777216], got 0"),
    (lambda: _FIELD.warp_landmarks(_PTS, n_candidates=2.0), TypeError,
     "n_candidates must be an int, got 2.0"),
    (lambda: _FIELD.warp_landmarks(_PTS, max_residual=0), ValueError,
     "max_residual must be > 0, got 0"),
    (lambda: _tampered_field_seed(-1), ValueError, f"seed must be {_SEED}, got -1"),
    # warp()
    (lambda: ew.warp(_IMG, visible=[True]), ValueError, "visible was given without landmarks"),
    (lambda: ew.warp([[0]]), TypeError, "image must be a numpy.ndarray, got list"),
    (lambda: ew.warp(np.zeros((4, 4), np.int64)), TypeError,
     "image dtype must be one of uint8, uint16, float32, float64, got int64"),
    (lambda: ew.warp(np.zeros(4, np.uint8)), ValueError,
     "image must be 2-D (H, W) or 3-D (H, W, C), got shape (4,)"),
    (lambda: ew.warp(np.zeros((0, 4), np.uint8)), ValueError,
     "image must not be empty, got shape (0, 4)"),
    (lambda: ew.warp(_IMG, border="clamp"), ValueError,
     "border must be one of 'constant', 'replicate', 'reflect', got 'clamp'"),
    (lambda: ew.warp(_IMG, _PTS, method=1), TypeError,
     "method must be a str, one of 'exact', 'paper', got 1"),
    # rotate()
    (lambda: ew.rotate(_IMG, angle_deg=None), TypeError,
     "angle_deg must be a real number, got None"),
    (lambda: ew.rotate(_IMG, angle_deg=1.0, center=3), ValueError,
     "center must be a pair (x, y), got 3"),
    (lambda: ew.rotate(_IMG, angle_deg=1.0, center=[[1], [1, 2]]), ValueError,
     "center must be a pair (x, y), got [[1], [1, 2]]"),
    (lambda: ew.rotate(_IMG, angle_deg=1.0, expand=1), TypeError, "expand must be a bool, got 1"),
    (lambda: ew.rotate(_IMG, angle_deg=1.0, border="wrap"), ValueError,
     "border must be one of 'constant', 'replicate', 'reflect', got 'wrap'"),
    (lambda: ew.rotate(_IMG, np.zeros((2, 3)), angle_deg=1.0), ValueError,
     "landmarks must have shape (K, 2), got (2, 3)"),
    (lambda: ew.rotate(_IMG, bbox=np.zeros(3), angle_deg=1.0), ValueError,
     "bbox must be 4 finite numbers (x1, y1, x2, y2), got array of shape (3,) and dtype float64"),
    (lambda: ew.rotate(_IMG, bbox=[0, 0, np.nan, 1], angle_deg=1.0), ValueError,
     "bbox must be 4 finite numbers (x1, y1, x2, y2), got [0, 0, nan, 1]"),
    # Warp
    (lambda: ew.Warp(4, 2.0), TypeError, "width must be an int, got 2.0"),
    (lambda: _WARP.affine(np.eye(3)), ValueError,
     "matrix must have shape (2, 3) (a forward affine map), got (3, 3)"),
    (lambda: _WARP.affine([[np.inf, 0, 0], [0, 1, 0]]), ValueError,
     "matrix must be finite, got [[inf, 0.0, 0.0], [0.0, 1.0, 0.0]]"),
    (lambda: _WARP.affine(np.eye(2, 3), out_shape=5), TypeError,
     "out_shape must be a pair (height, width) of ints, got 5"),
    (lambda: _WARP.affine(np.eye(2, 3), out_shape="ab"), TypeError,
     "out_shape must be a pair (height, width) of ints, got 'ab'"),
    (lambda: _WARP.affine(np.eye(2, 3), out_shape=(3, 0)), ValueError,
     f"out_shape[1] must be {_SIDE}, got 0"),
    (lambda: _WARP.affine(np.eye(2, 3), out_shape=(0, 3)), ValueError,
     f"out_shape[0] must be {_SIDE}, got 0"),
    (lambda: _WARP.rotate(np.nan), ValueError, "angle_deg must be finite, got nan"),
    (lambda: _WARP.rotate(1.0, center=(1.0, "a")), TypeError,
     "center must be a real number, got 'a'"),
    (lambda: _WARP.rotate(1.0, expand=None), TypeError, "expand must be a bool, got None"),
    (lambda: _WARP.crop(np.nan, 0, 2, 2), ValueError, "x must be finite, got nan"),
    (lambda: _WARP.crop(0, True, 2, 2), TypeError, "y must be a real number, got True"),
    (lambda: _WARP.crop(0, 0, 0, 2), ValueError, f"width must be {_SIDE}, got 0"),
    (lambda: _WARP.crop(0, 0, 2, -2), ValueError, f"height must be {_SIDE}, got -2"),
    (lambda: _WARP.resize(0, 2), ValueError, f"height must be {_SIDE}, got 0"),
    (lambda: _WARP.resize(2, 0), ValueError, f"width must be {_SIDE}, got 0"),
    (lambda: _WARP.elastic("field"), TypeError,
     "field must be an elasticwarp.ElasticField, got str"),
    (lambda: _WARP.elastic(_FIELD, seed=3), TypeError,
     "elastic takes a field or n_points/alpha/sigma/seed, not both"),
    (lambda: _WARP.elastic(_FIELD, n_points=4), TypeError,
     "elastic takes a field or n_points/alpha/sigma/seed, not both"),
    (lambda: _WARP.elastic(ew.ElasticField.sample(4, 6, seed=0)), ValueError,
     "field shape (4, 6) does not match the current shape (6, 4)"),
    (lambda: _WARP.apply_image(np.zeros((4, 6), np.uint8)), ValueError,
     "image shape (4, 6) does not match the Warp's input (H, W) = (6, 4)"),
    (lambda: _WARP.apply_image(_IMG, border="edge"), ValueError,
     "border must be one of 'constant', 'replicate', 'reflect', got 'edge'"),
    (lambda: _WARP.apply_image(_IMG, interpolation="cubic"), ValueError,
     "interpolation must be one of 'bilinear', 'nearest', got 'cubic'"),
    (lambda: _WARP.apply_image(_IMG, antialias=1), TypeError, "antialias must be a bool, got 1"),
    (lambda: _WARP.apply_image(_IMG, fill=[1, 2]), ValueError,
     "fill must be one number or 3 (one per channel), got [1, 2]"),
    (lambda: _WARP.apply_points(np.zeros((2, 1))), ValueError,
     "points must have shape (K, 2), got (2, 1)"),
    (lambda: _WARP.apply_points(_PTS, [1, 0, 1]), ValueError,
     "visible must have shape (2,) like its points, got (3,)"),
    (lambda: _WARP.apply_points(_PTS, method="fast"), ValueError,
     "method must be one of 'exact', 'paper', got 'fast'"),
    (lambda: _WARP.apply_points(_PTS, n_candidates=2**24 + 1), ValueError,
     "n_candidates must be in [1, 16777216], got 16777217"),
    (lambda: _WARP.apply_points(_PTS, max_residual=-1), ValueError,
     "max_residual must be > 0, got -1"),
    (lambda: _WARP.apply_boxes([0, 0, 1, 1]), ValueError,
     "boxes must have shape (N, 4) as (x1, y1, x2, y2), got (4,)"),
    (lambda: _WARP.apply_boxes([["a", "b", "c", "d"]]), TypeError,
     "boxes must hold real numbers, got dtype <U1"),
    (lambda: _WARP.source_map(np.float16), TypeError,
     "dtype must be float32 or float64, got float16"),
    (lambda: _tampered_warp([("resize", 2, 2)]), TypeError,
     "Warp pickle: stages must be a tuple, got list"),
    (lambda: _tampered_warp((), input_shape=5), TypeError,
     "input_shape must be a pair (height, width) of ints, got 5"),
    (lambda: _tampered_warp((("resize", 2, 2), ("shear", 1))), ValueError,
     "Warp pickle: stage 1 is not a known stage: ('shear', 1)"),
    (lambda: _tampered_warp(((),)), ValueError, "Warp pickle: stage 0 is not a known stage: ()"),
    (lambda: _tampered_warp((["crop", 0, 0, 2, 2],)), ValueError,
     "Warp pickle: stage 0 is not a known stage: ['crop', 0, 0, 2, 2]"),
    (lambda: _tampered_warp((("crop", 0, 0, 2),)), ValueError,
     "Warp pickle: stage 0 (crop) has 3 arguments, expected 4"),
    (lambda: _tampered_warp((("elastic", ("sampled", 3, 1.0, 2.0)),)), ValueError,
     "Warp pickle: stage 0 has a malformed field record ('sampled', 3, 1.0, 2.0)"),
    (lambda: _tampered_warp((("elastic", ("seeded", 3, 1.0, 2.0, 5)),)), ValueError,
     "Warp pickle: stage 0 has a malformed field record ('seeded', 3, 1.0, 2.0, 5)"),
    (lambda: _tampered_warp((("resize", 0, 2),)), ValueError, f"height must be {_SIDE}, got 0"),
    # warp_batch()
    (lambda: ew.warp_batch(np.zeros((4, 4)), seeds=[0]), ValueError,
     "images must be a (B, H, W) or (B, H, W, C) array or a list of images, got shape (4, 4)"),
    (lambda: ew.warp_batch("images", seeds=[0]), TypeError,
     "images must be an array or a list of arrays, got str"),
    (lambda: ew.warp_batch([_IMG, _IMG[..., 0].astype(bool)], seeds=[0, 1]), TypeError,
     "images[1] dtype must be one of uint8, uint16, float32, float64, got bool"),
    (lambda: ew.warp_batch([_IMG], seeds=5), TypeError,
     "seeds must be a sequence of 1 ints, got 5"),
    (lambda: ew.warp_batch([_IMG], seeds="0"), TypeError,
     "seeds must be a sequence of 1 ints, got '0'"),
    (lambda: ew.warp_batch([_IMG, _IMG], seeds=[0]), ValueError,
     "seeds must have one seed per image (2), got 1"),
    (lambda: ew.warp_batch([_IMG, _IMG], seeds=[0, -1]), ValueError,
     f"seeds[1] must be {_SEED}, got -1"),
    (lambda: ew.warp_batch([_IMG], visible=[[True]], seeds=[0]), ValueError,
     "visible was given without landmarks"),
    (lambda: ew.warp_batch([_IMG], 5, seeds=[0]), TypeError,
     "landmarks must be a sequence with one entry per image, got 5"),
    (lambda: ew.warp_batch([_IMG], [_PTS, _PTS], seeds=[0]), ValueError,
     "landmarks must have one entry per image (1), got 2"),
    (lambda: ew.warp_batch([_IMG], [_PTS], "v", seeds=[0]), TypeError,
     "visible must be a sequence with one entry per image, got 'v'"),
    (lambda: ew.warp_batch([_IMG, _IMG], [_PTS, None], [None, [True]], seeds=[0, 1]), ValueError,
     "visible[1] was given without landmarks[1]"),
    (lambda: ew.warp_batch([_IMG, _IMG], [_PTS, np.zeros(3)], seeds=[0, 1]), ValueError,
     "landmarks[1] must have shape (K, 2), got (3,)"),
    (lambda: ew.warp_batch([_IMG], [_PTS], [[True]], seeds=[0]), ValueError,
     "visible[0] must have shape (2,) like its points, got (1,)"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], n_points=-1), ValueError,
     "n_points must be in [0, 1048576], got -1"),
    (lambda: ew.warp_batch([np.zeros((2048, 2048), np.uint8)], seeds=[0], n_points=1025),
     ValueError, "n_points: 1025 impulses on 2048 x 2048 pixels are 4299161600 impulse-pixel "
     "terms, over the limit MAX_IMPULSE_WORK = 4294967296"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], alpha=-1), ValueError, "alpha must be >= 0, got -1"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], sigma=0), ValueError, "sigma must be > 0, got 0"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], border="wrap"), ValueError,
     "border must be one of 'constant', 'replicate', 'reflect', got 'wrap'"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], method="fast"), ValueError,
     "method must be one of 'exact', 'paper', got 'fast'"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], n_candidates=0), ValueError,
     "n_candidates must be in [1, 16777216], got 0"),
    (lambda: ew.warp_batch([_IMG], seeds=[0], max_residual=0), ValueError,
     "max_residual must be > 0, got 0"),
    (lambda: ew.warp_batch([_IMG[..., 0]], seeds=[0], fill=[1, 2]), ValueError,
     "fill must be one number or 1 (one per channel), got [1, 2]"),
]  # fmt: skip


@pytest.mark.parametrize(("call", "kind", "message"), MESSAGE_CASES)
def test_every_refusal_names_the_argument_and_what_it_got(call, kind, message):
    assert_refusal(call, kind, message)


def test_reprs_name_the_parameters():
    assert (
        repr(_FIELD) == "ElasticField(height=6, width=4, n_points=2, alpha=3.0, sigma=2.0, seed=7)"
    )
    arrays = ew.ElasticField.from_arrays(np.zeros((2, 3)), np.zeros((2, 3)))
    assert repr(arrays) == (
        "ElasticField(height=2, width=3, n_points=0, alpha=None, sigma=None, seed=None)"
    )
    chain = _WARP.crop(1.0, 0.5, 3, 4).elastic(_FIELD.__class__.sample(4, 3, seed=2))
    assert repr(chain) == "Warp(6, 4).crop(1.0, 0.5, 3, 4).elastic(seed=2, alpha=500.0, sigma=40.0)"


@pytest.mark.parametrize("dtype", ["<u2", ">u2", ">f4", ">f8"])
def test_a_big_endian_image_warps_as_its_native_twin(dtype):
    values = np.random.default_rng(1).integers(0, 1000, (6, 4, 3))
    image = values.astype(dtype)
    native = values.astype(np.dtype(dtype).newbyteorder("="))
    out = _FIELD.warp_image(image, border="reflect")
    assert out.dtype.isnative and out.dtype == native.dtype
    np.testing.assert_array_equal(out, _FIELD.warp_image(native, border="reflect"))


def test_a_fill_array_per_channel_is_the_fill_list():
    image = np.full((6, 4, 3), 9, np.uint8)
    moved = ew.Warp(6, 4).crop(2.0, 0.0, 4, 6)  # the two right columns lie outside
    listed = moved.apply_image(image, fill=[1, 2, 3])
    np.testing.assert_array_equal(moved.apply_image(image, fill=np.array([1, 2, 3])), listed)
    assert listed[:, 3].tolist() == [[1, 2, 3]] * 6 and listed[:, 0].tolist() == [[9, 9, 9]] * 6


def test_values_at_each_documented_limit_are_accepted():
    """The inclusive ends of every range check: 1-pixel sides, 0 impulses, alpha 0, seeds 0 and
    2**64 - 1, MAX_POINTS impulses, exactly MAX_IMPULSE_WORK, 2**24 candidates, 1 thread."""
    tiny = ew.ElasticField.sample(1, 1, n_points=0, alpha=0.0, sigma=1e-9, seed=0)
    assert tiny.shape == (1, 1) and len(tiny.points) == 0 and tiny.seed == 0
    assert ew.ElasticField.sample(1, 2, seed=2**64 - 1).seed == 2**64 - 1
    assert len(ew.ElasticField.sample(1, 1, n_points=2**20, seed=1).points) == 2**20
    side = 2048  # n_points x side² = MAX_IMPULSE_WORK exactly (evaluated only on first use)
    assert side * side * 1024 == ew._field.MAX_IMPULSE_WORK
    assert ew.ElasticField.sample(side, side, n_points=1024, seed=1).shape == (side, side)
    many = np.zeros((2**20, 2))
    assert (
        len(ew.ElasticField.from_impulses(1, 1, many, many, alpha=0.0, sigma=1.0).points) == 2**20
    )
    moved, shown = _FIELD.warp_landmarks([[1.0, 2.0]], method="paper", n_candidates=2**24,
                                         max_residual=1e-300)  # fmt: skip
    assert moved.shape == (1, 2) and shown.shape == (1,)
    one = ew.Warp(1, 1).crop(0.0, 0.0, 1, 1).resize(1, 1)
    assert one.shape == (1, 1)
    assert ew.Warp(6, 4).affine(np.eye(2, 3), out_shape=(1, 1)).shape == (1, 1)
    batch = ew.warp_batch([_IMG], seeds=[2**64 - 1], n_points=0, alpha=0.0)
    assert batch[0].field.seed == 2**64 - 1 and np.array_equal(batch[0].image, _IMG)
    before = ew.get_num_threads()
    try:
        ew.set_num_threads(1)
        assert ew.get_num_threads() == 1
    finally:
        ew.set_num_threads(before)


@pytest.mark.parametrize(
    ("argument", "value", "kind", "message"),
    [
        ("alpha", -1.0, ValueError, "alpha must be >= 0, got -1"),
        ("alpha", "big", TypeError, "alpha must be a real number, got 'big'"),
        ("sigma", 0.0, ValueError, "sigma must be > 0, got 0"),
        ("n_points", 2**20 + 1, ValueError, "n_points must be in [0, 1048576], got 1048577"),
        ("p", 1.5, ValueError, "p must be in [0, 1], got 1.5"),
        ("p", -0.25, ValueError, "p must be in [0, 1], got -0.25"),
        ("p", "often", TypeError, "p must be a real number, got 'often'"),
        ("p", float("nan"), ValueError, "p must be finite, got nan"),
        ("border", "bogus", ValueError,
         "border must be one of 'constant', 'replicate', 'reflect', got 'bogus'"),
        ("method", "magic", ValueError, "method must be one of 'exact', 'paper', got 'magic'"),
    ],
)  # fmt: skip
def test_adapter_settings_refusals_by_their_exact_message(argument, value, kind, message):
    """The settings check the adapters share (albumentations' pydantic schema answers first
    there, so the torchvision one shows it)."""
    from elasticwarp.torchvision import ElasticWarp

    with pytest.raises(kind) as error:
        ElasticWarp(**{argument: value})
    assert str(error.value) == message


def test_adapter_settings_accept_the_ends_of_p():
    from elasticwarp.torchvision import ElasticWarp

    assert [ElasticWarp(p=p, n_points=0, alpha=0.0).p for p in (0, 1)] == [0.0, 1.0]


def test_field_arrays_are_read_only():
    """SPEC: fields are immutable; their arrays cannot be written (for every constructor)."""
    sampled = ew.ElasticField.sample(5, 4, n_points=2, seed=3)
    built = ew.ElasticField.from_impulses(5, 4, sampled.points, sampled.values, alpha=1, sigma=2)
    given = ew.ElasticField.from_arrays(np.zeros((5, 4)), np.ones((5, 4)))
    for field in (sampled, built, given):
        for name in ("dx", "dy", "points", "values"):
            array = getattr(field, name)
            assert not array.flags.writeable, name
            with pytest.raises(ValueError, match="read-only"):
                array[...] = 0


def test_numbers_from_10_to_the_20_on_are_shown_like_g():
    """compact(): ints below 10**20 whole, from 10**20 on as %g."""
    for seed, shown in ((10**20 - 1, "99999999999999999999"), (10**20, "1e+20")):
        with pytest.raises(ValueError) as error:
            ew.ElasticField.sample(2, 2, seed=seed)
        assert str(error.value) == f"seed must be {_SEED}, got {shown}"


def test_from_arrays_copies_even_a_float32_c_array():
    dx, dy = np.zeros((3, 4), np.float32), np.ones((3, 4), np.float32)
    field = ew.ElasticField.from_arrays(dx, dy)
    assert dx.flags.writeable and dy.flags.writeable  # the caller's arrays are untouched
    dx[0, 0] = 5.0
    assert field.dx[0, 0] == 0.0 and not np.shares_memory(field.dy, dy)


def test_rotate_takes_integer_boxes_and_a_fill_per_channel():
    image = np.full((9, 11, 3), 200, np.uint8)
    as_int = ew.rotate(image, bbox=np.array([2, 1, 8, 6]), angle_deg=25.0)
    as_float = ew.rotate(image, bbox=np.array([2.0, 1.0, 8.0, 6.0]), angle_deg=25.0)
    assert as_int.bbox.dtype == np.float64 and np.array_equal(as_int.bbox, as_float.bbox)
    with pytest.raises(TypeError) as error:
        ew.rotate(image, bbox=["a", "b", "c", "d"], angle_deg=1.0)
    assert str(error.value) == "bbox must hold real numbers, got dtype <U1"
    filled = ew.rotate(image, angle_deg=45.0, border="constant", fill=[1, 2, 3]).image
    assert filled[0, 0].tolist() == [1, 2, 3] and filled[filled.shape[0] // 2, 5].tolist() == [
        200, 200, 200,
    ]  # fmt: skip


def test_the_adapters_step_uses_every_setting_and_keeps_label_maps_exact():
    from elasticwarp._augment import ElasticSettings, warp_array

    settings = ElasticSettings(alpha=7.0, sigma=3.0, n_points=5, p=1.0, border="constant",
                               method="exact")  # fmt: skip
    field = settings.warp(9, 8, seed=4).fields[0]
    assert (len(field.points), field.alpha, field.sigma, field.seed) == (5, 7.0, 3.0, 4)
    labels = np.arange(72, dtype=np.int32).reshape(9, 8)
    shifted = ew.Warp(9, 8).crop(2.0, 0.0, 8, 9)  # the two right columns lie outside
    out = warp_array(shifted, labels, nearest=True, border="constant", fill=-7)
    assert out.dtype == np.int32
    assert (out[:, 6:] == -7).all() and np.array_equal(out[:, :6], labels[:, 2:])


def test_a_field_beyond_float32_is_a_clean_error_without_a_warning():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's overflow warning would surface as an error
        with pytest.raises(ValueError, match=r"^dx must be finite \(in float32\)$"):
            ew.ElasticField.from_arrays(np.full((2, 2), 1e39), np.zeros((2, 2)))
