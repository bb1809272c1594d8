import argparse

import pytest

from mvio.cli.argtypes import comma_list


def test_comma_list_parses_ints_and_floats_and_names_the_bad_token():
    assert comma_list(int)("375, 750,1500") == (375, 750, 1500)
    assert comma_list(float)("0.1,0") == (0.1, 0.0)
    with pytest.raises(argparse.ArgumentTypeError, match=r"got 'x' in '8,x'"):
        comma_list(int)("8,x")
    with pytest.raises(argparse.ArgumentTypeError, match=r"got '1.5' in '1,1.5'"):
        comma_list(int)("1,1.5")  # not silently truncated
    with pytest.raises(argparse.ArgumentTypeError, match=r"got '' in '0,1,'"):
        comma_list(int)("0,1,")
    with pytest.raises(argparse.ArgumentTypeError, match="finite"):
        comma_list(float)("1,nan")


def test_comma_list_refuses_an_empty_list_unless_allowed():
    with pytest.raises(argparse.ArgumentTypeError, match="got nothing"):
        comma_list(int)("")
    assert comma_list(int, allow_empty=True)(" ") == ()
