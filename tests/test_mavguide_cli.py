"""The ``mavguide`` command line: ``--version``, and ``run``'s configuration from a file, the options
``--connect/--mission/--obstacles/--fence``, or both (no vehicle: ``--check-config`` and
:func:`mavguide.service.run.build_config`)."""

from __future__ import annotations

import argparse
import importlib.metadata
import subprocess
import sys
from pathlib import Path

import pytest

import mavguide
from mavguide.cli import main
from mavguide.config import ConfigError
from mavguide.service.run import add_arguments, build_config

SQUARE = Path(__file__).parent / "e2e" / "data" / "square.waypoints"
FENCE = "QGC WPL 110\n"  # the content is read by the service, not by the configuration


def run_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(argv)


def mission_files(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "m.waypoints").write_text(SQUARE.read_text())
    (folder / "o.yaml").write_text("obstacles: []\n")
    (folder / "f.fence").write_text(FENCE)


def cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """``mavguide ARGV`` in this process: (exit code, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as e:  # argparse: --version, --help, usage errors
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out, out.err


# -- --version ------------------------------------------------------------------------------------


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = cli(capsys, "--version")
    assert code == 0 and out == f"mavguide {mavguide.__version__}\n" and err == ""


def test_version_is_the_installed_metadata_version() -> None:
    # pyproject.toml reads the version from mavguide.__version__: one source
    assert importlib.metadata.version("mavguide") == mavguide.__version__


def test_version_as_a_command() -> None:
    r = subprocess.run([sys.executable, "-m", "mavguide", "--version"], capture_output=True, text=True,
                       timeout=60)
    assert (r.returncode, r.stdout.strip(), r.stderr) == (0, f"mavguide {mavguide.__version__}", "")


# -- run without a config file --------------------------------------------------------------------


def test_run_options_alone_make_a_configuration(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mission_files(tmp_path / "here")
    monkeypatch.chdir(tmp_path / "here")
    cfg = build_config(run_args("--connect", "udpout:127.0.0.1:5760", "--mission", "m.waypoints",
                                "--obstacles", "o.yaml", "--fence", "f.fence"))
    here = (tmp_path / "here").resolve()
    assert cfg.link.connection == "udpout:127.0.0.1:5760"
    # relative to the current directory, made absolute
    assert (cfg.mission.file, cfg.mission.obstacles, cfg.mission.fence) == (
        str(here / "m.waypoints"), str(here / "o.yaml"), str(here / "f.fence"))
    # everything else: the built-in defaults; the logs go below the current directory
    assert cfg.behaviour.end == "mission" and cfg.link.time_scale == 1.0
    assert not cfg.behaviour.set_guid_options
    assert cfg.path(cfg.log.directory or "") == here / "logs"


def test_run_without_connect_uses_the_default_connection(tmp_path: Path) -> None:
    mission_files(tmp_path)
    cfg = build_config(run_args("--mission", str(tmp_path / "m.waypoints")))
    from mavguide.service.config import LinkConfig

    assert cfg.link.connection == LinkConfig().connection


def test_check_config_with_options_only(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    mission_files(tmp_path)
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, "run", "--connect", "udpout:127.0.0.1:5760", "--mission", "m.waypoints",
                         "--check-config")
    assert code == 0, err
    assert "configuration OK" in out and "--connect --mission" in out and err == ""


# -- run with a config file: the options replace its settings or fill its mission section ----------


def test_options_replace_the_files_settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    mission_files(tmp_path / "conf")
    mission_files(tmp_path / "cwd")
    cfg_file = tmp_path / "conf" / "service.yaml"
    cfg_file.write_text("link: {connection: 'udpout:127.0.0.1:9', time_scale: 4}\n"
                        "mission: {file: m.waypoints, obstacles: o.yaml, fence: f.fence, box_margin_m: 7}\n"
                        "behaviour: {end: hover}\n")
    monkeypatch.chdir(tmp_path / "cwd")
    cfg = build_config(run_args("--config", str(cfg_file), "--connect", "udpout:127.0.0.1:5760",
                                "--mission", "m.waypoints"))
    conf, cwd = (tmp_path / "conf").resolve(), (tmp_path / "cwd").resolve()
    assert cfg.link.connection == "udpout:127.0.0.1:5760" and cfg.link.time_scale == 4.0
    assert cfg.path(cfg.mission.file) == cwd / "m.waypoints"
    # what the options do not name stays the file's (relative to the file's folder)
    assert cfg.path(cfg.mission.obstacles or "") == conf / "o.yaml"
    assert cfg.path(cfg.mission.fence or "") == conf / "f.fence"
    assert cfg.mission.box_margin_m == 7.0 and cfg.behaviour.end == "hover"


def test_options_fill_a_file_without_a_mission_section(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    mission_files(tmp_path)
    cfg_file = tmp_path / "behaviour.yaml"
    cfg_file.write_text("behaviour: {set_guid_options: true, exit_when_hovering_s: 1}\n")
    cfg = build_config(run_args("--config", str(cfg_file), "--mission", str(tmp_path / "m.waypoints")))
    assert cfg.mission.file == str(tmp_path / "m.waypoints") and cfg.behaviour.exit_when_hovering_s == 1.0
    # without --mission the file alone is refused as before
    code, _, err = cli(capsys, "run", "--config", str(cfg_file), "--check-config")
    assert code == 2 and "mission: Field required" in err


def test_options_replace_a_missing_file_of_the_config(tmp_path: Path) -> None:
    mission_files(tmp_path / "cwd")
    cfg_file = tmp_path / "service.yaml"
    cfg_file.write_text("mission: {file: not-there.waypoints}\n")
    m = str(tmp_path / "cwd" / "m.waypoints")
    cfg = build_config(run_args("--config", str(cfg_file), "--mission", m))
    assert Path(cfg.mission.file).name == "m.waypoints"


def test_an_empty_config_file_with_options(tmp_path: Path) -> None:
    mission_files(tmp_path)
    cfg_file = tmp_path / "empty.yaml"
    cfg_file.write_text("")
    cfg = build_config(run_args("--config", str(cfg_file), "--mission", str(tmp_path / "m.waypoints")))
    assert Path(cfg.base_dir) == tmp_path.resolve()


def test_connect_on_every_interface_needs_the_files_permission(tmp_path: Path) -> None:
    mission_files(tmp_path)
    cfg_file = tmp_path / "service.yaml"
    cfg_file.write_text("link: {allow_all_interfaces: true, time_scale: 2}\n")
    m = str(tmp_path / "m.waypoints")
    any_interface = ("--connect", "udpin:0.0.0.0:14550")
    cfg = build_config(run_args("--config", str(cfg_file), "--mission", m, *any_interface))
    assert cfg.link.connection == "udpin:0.0.0.0:14550" and cfg.link.time_scale == 2.0
    with pytest.raises(ConfigError, match=r"^--connect: .*every interface"):
        build_config(run_args("--mission", m, *any_interface))


# -- bad values: one line naming the option, exit 2, no traceback ---------------------------------


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--connect", "udpout:127.0.0.1:5760"], "error: --mission: a mission file is needed"),
        (["--mission", "nope.waypoints"], "error: --mission: file not found: "),
        (["--mission", "."], "error: --mission: is a directory, not a file: "),
        (["--mission", ""], "error: --mission: file not found: ''"),
        (["--mission", "m.waypoints", "--obstacles", "nope.yaml"], "error: --obstacles: file not found: "),
        (["--mission", "m.waypoints", "--fence", "nope.fence"], "error: --fence: file not found: "),
        (["--mission", "m.waypoints", "--mission", "nope.waypoints"], "error: --mission: file not found: "),
        (["--mission", "m.waypoints", "--connect", "  "], "error: --connect: must not be empty"),
        (["--mission", "m.waypoints", "--connect", "udpin:0.0.0.0:14550"],
         "error: --connect: connection 'udpin:0.0.0.0:14550' listens on every interface"),
        (["--mission", "m.waypoints", "--connect", "udp::14550"],
         "error: --connect: connection 'udp::14550'"),
    ],
)
@pytest.mark.parametrize("check", [True, False])
def test_bad_option_values(capsys: pytest.CaptureFixture[str], tmp_path: Path,
                           monkeypatch: pytest.MonkeyPatch, argv: list[str], message: str,
                           check: bool) -> None:
    mission_files(tmp_path)
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, "run", *argv, *(["--check-config"] if check else []))
    assert code == 2 and out == ""
    assert err.startswith(message) and err.count("\n") == 1, err


def test_a_bad_option_with_a_config_file_names_the_option(capsys: pytest.CaptureFixture[str], tmp_path: Path
                                                          ) -> None:
    mission_files(tmp_path)
    cfg_file = tmp_path / "service.yaml"
    cfg_file.write_text("mission: {file: m.waypoints}\n")
    code, _, err = cli(capsys, "run", "--config", str(cfg_file), "--obstacles", str(tmp_path / "x.yaml"),
                       "--check-config")
    assert code == 2 and err == f"error: --obstacles: file not found: {tmp_path / 'x.yaml'}\n"


def test_a_bad_option_as_a_command_has_no_traceback(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "mavguide", "run", "--connect", "udpout:127.0.0.1:5760",
                        "--mission", "nope.waypoints"], capture_output=True, text=True, timeout=60,
                       cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == f"error: --mission: file not found: {tmp_path.resolve() / 'nope.waypoints'}\n"


def test_run_help_names_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = cli(capsys, "run", "--help")
    assert code == 0
    for option in ("--config", "--connect", "--mission", "--obstacles", "--fence", "--check-config"):
        assert option in out
