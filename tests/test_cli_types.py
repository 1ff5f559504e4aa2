"""The command line's value types: what they accept, and that every sub-command refuses a bad
value in one line with exit code 2 (argparse), naming the option and the allowed range."""

import argparse

import pytest

from c3d_asv import cli_types as ct
from c3d_asv.cli import main


@pytest.mark.parametrize("fn, text, value", [
    (ct.positive_float, "0.25", 0.25), (ct.positive_float, "1e3", 1000.0),
    (ct.nonnegative_float, "0", 0.0), (ct.positive_int, "3", 3), (ct.nonnegative_int, "0", 0),
    (ct.seed, "4294967295", 2**32 - 1), (ct.seed_list, "3, 1,,2", (3, 1, 2)),
    (ct.positive_int_list, "1,10", (1, 10)), (ct.names, "a, b", ("a", "b")),
])
def test_accepted_values(fn, text, value):
    assert fn(text) == value


@pytest.mark.parametrize("fn, text, says", [
    (ct.positive_float, "0", "> 0"), (ct.positive_float, "-1", "> 0"), (ct.positive_float, "inf", "finite"),
    (ct.positive_float, "nan", "finite"), (ct.positive_float, "x", "not a number"),
    (ct.nonnegative_float, "-0.1", ">= 0"), (ct.positive_int, "0", ">= 1"), (ct.positive_int, "1.5", "whole"),
    (ct.nonnegative_int, "-1", ">= 0"), (ct.seed, "4294967296", "[0, 2^32)"), (ct.seed, "-1", "[0, 2^32)"),
    (ct.seed_list, "1,x", "whole"), (ct.positive_int_list, " , ", "at least one"),
    (ct.positive_int_list, "1,0", ">= 1"), (ct.names, ",", "at least one"),
])
def test_refused_values_say_why(fn, text, says):
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        fn(text)
    assert says in str(exc.value)


@pytest.mark.parametrize("argv, option", [
    (["run", "nominal", "--seed", "-1"], "--seed"),
    (["reproduce", "--jobs", "0"], "--jobs"),
    (["train", "--epochs", "-2"], "--epochs"),
    (["evaluate", "--horizons", "0"], "--horizons"),
    (["ros", "backseat", "--timeout", "nan"], "--timeout"),
    (["ros", "frontseat", "nominal", "--speed", "0"], "--speed"),
])
def test_every_command_refuses_a_bad_number_in_one_line(argv, option, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert f"argument {option}:" in err[-1] and "Traceback" not in "\n".join(err)
