import pytest

from kgs4d._options import fits_default


@pytest.mark.parametrize(
    ("value", "default", "fits"),
    [
        (3, 1.0, True),
        (2.5, 1.0, True),
        (True, 1.0, False),
        (True, 1, False),
        (1.0, 1, False),
        (0, False, False),
        (False, True, True),
        ([1, 2], (3, 4), True),
        ("a", (3, 4), False),
        ("4", 4, False),
        ("x", "y", True),
        (3, None, True),
    ],
)
def test_a_value_fits_the_type_of_its_default(value, default, fits):
    assert fits_default(value, default) is fits
