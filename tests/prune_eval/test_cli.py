from importlib.metadata import version

from typer.testing import CliRunner

from prune_eval.cli import STACK, app
from prune_eval.ik.flow import WEIGHTS_PATH
from prune_eval.robot import URDF_PATH

runner = CliRunner()


def test_info_lists_the_installed_stack_and_the_shipped_assets():
    """The dev install has every part of the stack: --strict passes, and each package is shown with
    the version its installed metadata gives, the URDF and the weights with the paths they ship at."""
    r = runner.invoke(app, ["info", "--strict"])
    assert r.exit_code == 0, r.output
    text = " ".join(r.output.split())
    for dist in STACK:
        assert f"{dist} {version(dist)}" in " ".join(text.replace("│", " ").split()), dist
    assert URDF_PATH.name == "panda_pruner.urdf" and URDF_PATH.exists() and URDF_PATH.is_relative_to(
        WEIGHTS_PATH.parents[2])
    flat = r.output.replace("\n", "").replace("│", "").replace(" ", "")
    assert str(URDF_PATH).replace(" ", "") in flat and str(WEIGHTS_PATH).replace(" ", "") in flat


def test_commands_without_the_eval_extra_name_it(monkeypatch, tmp_path):
    """Without the eval extra every command but `info` is one line naming the pip command; `info`
    still runs and says which extra is missing."""
    from prune_data import extras

    # a module that no environment has stands for an install without the eval extra
    monkeypatch.setitem(extras.EXTRAS, "eval", ("prune_toolchain_absent_module",))
    r = runner.invoke(app, ["report", str(tmp_path), "-o", str(tmp_path / "rep")])
    assert r.exit_code == 1, r.output
    assert ("prune-eval report needs the 'eval' extra: pip install 'prune-toolchain[eval]' (not installed: "
            "prune_toolchain_absent_module)") in " ".join(r.output.split())
    assert "Traceback" not in r.output and not (tmp_path / "rep").exists()
    r = runner.invoke(app, ["info"])
    assert r.exit_code == 0 and "the 'eval' extra is not installed: pip install 'prune-toolchain[eval]'" in r.output
