import dataclasses

import pytest

from kgs4d._options import field_default, fits_default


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


def test_the_default_of_a_field_comes_from_its_default_or_its_factory():
    @dataclasses.dataclass
    class Options:
        plain: float = 0.5
        made: tuple[int, ...] = dataclasses.field(default_factory=lambda: (1, 2))
        required: int = dataclasses.field(kw_only=True)

    plain, made, required = dataclasses.fields(Options)
    assert field_default(plain) == 0.5
    assert field_default(made) == (1, 2)
    assert field_default(required) is None
