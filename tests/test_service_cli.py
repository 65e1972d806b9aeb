"""Bad flags of `liftshield building`, `controller` and `demo`: one line, exit 2, nothing started."""

import pytest

from liftshield import cli


@pytest.mark.parametrize("argv, words", [
    (["building", "--speed", "fast"], "--speed"),
    (["building", "--speed", "0"], "--speed"),
    (["building", "--speed", "inf"], "--speed"),
    (["building", "--episodes", "0"], "--episodes"),
    (["building", "--steps", "0"], "--steps"),
    (["building", "--deadline-ms", "-1"], "--deadline-ms"),
    (["building", "--wait-controller", "-1"], "--wait-controller"),
    (["building", "--traffic", "rush_hour"], "unknown pattern"),
    (["building", "--building-id", "a/b"], "building id"),
    (["building", "--building-id", "*"], "building id"),
    (["building", "--seed", "1000000"], "training seeds"),
    (["building", "--config", "/nonexistent.toml"], "cannot read config"),
    (["building", "--arrivals", "/nonexistent.csv"], "cannot read arrival log"),
    (["building", "--zenoh-config", "/nonexistent.json5", "--wait-controller", "0"], "--zenoh-config"),
    (["building", "--listen", "nonsense/endpoint", "--wait-controller", "0"], "zenoh"),
    (["building", "--metrics-port", "70000"], "--metrics-port"),
    (["controller", "--policy", "etd", "--max-buildings", "0"], "--max-buildings"),
    (["controller", "--policy", "etd", "--log-format", "xml"], "--log-format"),
    (["controller", "--policy", "etd", "--controller-id", "a/b"], "--controller-id"),
    (["controller", "--policy", "etd", "--controller-id", "status"], "--controller-id"),
    (["bench", "authority", "--attack", "nope"], "unknown attack"),
    (["demo", "--episodes", "0"], "--episodes"),
    (["demo", "--traffic", "nope"], "unknown pattern"),
    (["demo", "--speed", "slow"], "--speed"),
])
def test_bad_flags_exit_2_with_one_line(argv, words, capsys):
    try:
        code = cli.main(argv)
    except SystemExit as exit:  # argparse's own refusals
        code = exit.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1, err
