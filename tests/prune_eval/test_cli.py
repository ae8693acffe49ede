from typer.testing import CliRunner

from prune_eval.cli import app, panda_urdf, stack_status

runner = CliRunner()


def test_info_lists_the_stack():
    r = runner.invoke(app, ["info", "--strict"])
    status = stack_status()
    missing = [n for n, v in status.items() if v is None]
    assert (r.exit_code == 0) == (not missing and panda_urdf() is not None), r.output
    for name in status:
        assert name in r.output
    assert "panda_pruner.urdf" in r.output and "IK flow weights" in r.output


def test_panda_urdf_is_found():
    path = panda_urdf()
    assert path is not None and path.name == "panda.urdf"
