"""The `rbmtransfer` command's own surface: --version, a bare call, one help line per job."""
import pytest

import rbmtransfer
from rbmtransfer import cli


def test_version_prints_the_package_version(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"rbmtransfer {rbmtransfer.__version__}"


def test_a_bare_call_prints_what_there_is_to_run(capsys):
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: rbmtransfer") and "required" not in err
    for group in ("bench", "validate", "run", "info", "compare"):
        assert group in err


@pytest.mark.parametrize("group", ["bench", "validate", "run"])
def test_each_job_has_one_help_line(group, capsys):
    with pytest.raises(SystemExit):
        cli.main([group, "--help"])
    out = capsys.readouterr().out
    for (g, name), line in cli._JOB_HELP.items():
        if g == group:
            assert name in out and line.split()[0] in out
    assert set(cli._JOB_HELP) == set(cli.JOBS)
