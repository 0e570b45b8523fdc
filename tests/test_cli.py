"""The CLI contract every command follows: help, progress, quiet, report, exit codes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from urllib.parse import unquote

import pytest
from conftest import OPENUSD, SAMPLES, run_cli

from volskin_cli import cli as cli_module


def test_help_explains_exit_codes(cli):
    result = cli("bake", "--help")
    assert result.returncode == 0
    for text in ("--frames", "--method", "--report", "ALF_PROGRESS", "Exit codes", "66", "73"):
        assert text in result.stdout


def test_farm_progress_lines_on_stdout_when_not_a_terminal(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda")
    assert result.returncode == 0
    lines = result.stdout.splitlines()
    assert lines and all(line.startswith("ALF_PROGRESS ") and line.endswith("%")
                         for line in lines)
    assert lines[-1] == "ALF_PROGRESS 100%"
    percents = [int(line.split()[1][:-1]) for line in lines]
    assert percents == sorted(percents)
    assert "volskin: baked 1 mesh(es)" in result.stderr


def test_quiet_silences_the_summary_never_a_warning_nor_the_farm_lines(tmp_path, cli):
    """-q drops the summary (and a terminal's bar); warnings still reach stderr and a farm's
    log still gets the ALF_PROGRESS lines; --progress none drops those."""
    out = tmp_path / "out.usda"
    result = cli("bake", SAMPLES / "elbow.usda", out, "--quiet", "--fps", "30")
    assert result.returncode == 0
    assert result.stderr.splitlines() == [
        "volskin: warning: --fps 30 applies to glTF input only; USD keeps the stage's rate "
        "(24 fps)"]
    lines = result.stdout.splitlines()
    assert lines[-1] == "ALF_PROGRESS 100%" and all(line.startswith("ALF_PROGRESS ")
                                                    for line in lines)
    result = cli("bake", SAMPLES / "elbow.usda", out, "--quiet", "--progress", "none")
    assert result.returncode == 0 and result.stdout == "" and result.stderr == ""
    result = cli("stitch", "--verify", out, "-q")
    assert result.returncode == 65 and len(result.stderr.splitlines()) == 1


def test_report_json(tmp_path, cli):
    report_path = tmp_path / "report.json"
    result = cli("bake", OPENUSD / "bakeSkinning" / "lbs.usda", tmp_path / "out.usdc",
                 "--method", "none", "--report", report_path, "-q")
    assert result.returncode == 0
    report = json.loads(report_path.read_text())
    assert report["method"] == "none"
    assert report["summary"]["meshes"] == 4
    assert report["summary"]["rigid_prims"] == 3
    assert {m["prim_path"] for m in report["meshes"]} == {
        "/Root/Mesh", "/Root/MeshWithNormals", "/Root/MeshWithFaceVaryingNormals", "/Root/Curves"}
    assert all(m["frames"] == 30 for m in report["meshes"])


def test_report_to_stdout_is_pure_json(tmp_path, cli):
    result = cli("bake", SAMPLES / "elbow.usda", tmp_path / "out.usda", "--report", "-")
    assert result.returncode == 0
    assert json.loads(result.stdout)["summary"]["frames"] == 24


# -- one line per error, warnings routed, signals -------------------------------------------
def wrapped_cli(prelude: str, *args, **kwargs) -> subprocess.CompletedProcess:
    """The real ``volskin`` main after ``prelude`` (Python) patched the library in-process."""
    script = f"import sys\n{prelude}\nsys.argv = ['volskin', *sys.argv[1:]]\n" \
             "from volskin_cli.cli import main\nmain()\n"
    return subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True,
                          text=True, timeout=300, stdin=subprocess.DEVNULL, **kwargs)


@pytest.mark.parametrize("args", [
    ["bake"], ["bake", "in.usda"], ["bake", "--method", "fast", "a.usda", "b.usda"],
    ["bake", "--no-such-flag"], ["nosuchcommand"], ["bake", "a.usda", "b.usda", "--frames", "x"],
    ["preview", "a.usda", "--out", "p.png"],
])
def test_usage_errors_are_one_prefixed_line(args, cli):
    result = cli(*args)
    assert result.returncode == 2
    assert result.stdout == ""
    (line,) = result.stderr.splitlines()
    assert line.startswith("volskin: error: ") and "--help" in line


def test_help_and_version_stay_complete(cli):
    assert cli("--version").stdout.startswith("volskin, version")
    assert len(cli("bake", "-h").stdout.splitlines()) > 30


def test_usd_warnings_become_deduplicated_volskin_warnings(tmp_path, cli):
    source = tmp_path / "in.usda"
    source.write_text((SAMPLES / "elbow.usda").read_text() + "".join(
        f'\ndef "Missing{k}" (\n    references = @./nothere{k}.usda@\n)\n{{\n}}\n'
        for k in range(3)))
    result = cli("bake", source, tmp_path / "out.usdc", "--method", "none", "--progress", "none",
                 "--report", tmp_path / "r.json", "--allow-missing-layers")
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert all(line.startswith("volskin: ") for line in lines), result.stderr
    missing = [line for line in lines if "Could not open asset" in line and "USD: " in line]
    assert len(missing) == 3 and len(set(missing)) == 3
    assert missing == sorted(missing)  # USD composes on threads: the order is volskin's
    assert all(line.startswith("volskin: warning: USD: ") for line in missing)
    ignored = [line for line in lines if line.startswith("volskin: warning: missing layer")]
    assert len(ignored) == 3  # volskin's own word for --allow-missing-layers, one per arc
    assert "0x" not in result.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    assert sum("Could not open asset" in w for w in report["warnings"]) == 6
    quiet = cli("bake", source, tmp_path / "out.usdc", "-q", "--allow-missing-layers").stderr
    # -q silences the progress and the summary, never a warning
    assert quiet.splitlines() == [line for line in lines if line.startswith("volskin: warning")]


def test_usd_diagnostics_sort_by_what_is_reported():
    """Which thread reports a warning, and at what address, changes from run to run: the order
    is by the warning's text as reported, each diagnostic keeping its following lines."""
    def tf(message, thread=False):
        where = " (secondary thread)" if thread else ""
        return f"Warning{where}: in _Report at line 12 of /src/pcp.cpp -- {message}"

    first = "\n".join([tf("Z at <0x7f01>"), "  detail of Z", tf("Y at <0x7f02>", thread=True)])
    second = "\n".join([tf("Y at <0x9a03>"), tf("Z at <0x9a04>", thread=True), "  detail of Z"])
    assert (cli_module._in_stable_order(first) == cli_module._in_stable_order(second)
            == [["USD: Y at"], ["USD: Z at", "detail of Z"]])


def test_numpy_runtime_warnings_become_volskin_warnings(tmp_path):
    prelude = ("import importlib, warnings\nimport numpy as np\n"
               "b = importlib.import_module('volskin_cli.bake')\norig = b.bake_mesh\n"
               "def noisy(*a, **k):\n    np.log(np.zeros(3))\n    np.float64(1) / 0\n"
               "    return orig(*a, **k)\nb.bake_mesh = noisy\n")
    result = wrapped_cli(prelude, "bake", SAMPLES / "elbow.usda", tmp_path / "o.usda",
                         "--method", "none", "--progress", "none")
    assert result.returncode == 0, result.stderr
    lines = result.stderr.splitlines()
    assert all(line.startswith("volskin: ") for line in lines), result.stderr
    assert any(line.startswith("volskin: warning: RuntimeWarning: divide by zero")
               for line in lines), result.stderr
    flood = prelude.replace("    return orig", "    for i in range(40):\n"
                                              "        warnings.warn(f'w{i}', RuntimeWarning)\n"
                                              "    return orig")
    result = wrapped_cli(flood, "bake", SAMPLES / "elbow.usda", tmp_path / "o.usda", "--method",
                         "none", "--progress", "none")
    assert result.returncode == 0, result.stderr
    warned = [line for line in result.stderr.splitlines() if "warning:" in line]
    assert len(warned) == 10 and "more distinct warnings not shown" in warned[-1], warned


SIGNAL_AT = """
import os, signal
from volskin_cli import _atomic
publish = _atomic._publish
def publish_then_signal(temps, finals):
    publish(temps, finals)
    signal.raise_signal(signal.{name})
_atomic._publish = publish_then_signal
"""


@pytest.mark.parametrize("name, code, what", [("SIGTERM", 143, "terminated (SIGTERM)"),
                                               ("SIGINT", 130, "interrupted (SIGINT)")])
def test_signal_just_after_the_rename_says_the_output_was_written(name, code, what, tmp_path):
    out = tmp_path / "out.gltf"
    first = wrapped_cli("", "bake", SAMPLES / "elbow.usda", out, "--method", "none", "-q",
                        "--frames", "1-3")  # a previous pair, whose .bin must go
    assert first.returncode == 0, first.stderr
    result = wrapped_cli(SIGNAL_AT.format(name=name), "bake", SAMPLES / "elbow.usda", out,
                         "--method", "none", "-q")
    assert result.returncode == code, result.stderr
    buffer = tmp_path / unquote(json.loads(out.read_text())["buffers"][0]["uri"])
    assert result.stderr == f"volskin: error: {what} after writing {buffer}, {out}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([buffer.name, "out.gltf"])


def test_signal_during_the_renames_is_deferred_until_all_are_done(tmp_path):
    prelude = ("import os, signal\nfrom volskin_cli import _atomic\nreplace = os.replace\n"
               "def replace_and_signal(a, b):\n    replace(a, b)\n"
               "    signal.raise_signal(signal.SIGTERM)\n"
               "_atomic.os.replace = replace_and_signal\n")
    out = tmp_path / "out.gltf"
    result = wrapped_cli(prelude, "bake", SAMPLES / "elbow.usda", out, "--method", "none", "-q")
    assert result.returncode == 143, result.stderr
    assert "after writing" in result.stderr and str(out) in result.stderr
    buffer = unquote(json.loads(out.read_text())["buffers"][0]["uri"])
    assert (tmp_path / buffer).is_file() and buffer.startswith("out.")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([buffer, "out.gltf"])


@pytest.mark.parametrize("name, code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_signal_outside_the_library_run_keeps_its_exit_code(name, code, tmp_path):
    prelude = (f"import signal\nfrom volskin_cli import report\n"
               f"report.BakeReport.summary_line = lambda self: "
               f"signal.raise_signal(signal.{name})\n")
    out = tmp_path / "o.usda"
    result = wrapped_cli(prelude, "bake", SAMPLES / "elbow.usda", out, "--method", "none",
                         "--progress", "none")
    assert result.returncode == code, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith("volskin: error: ") and f"after writing {out}" in line
    assert "Aborted" not in result.stderr


NATIVE_STALL = """
import importlib, sys, time
from pxr import Usd
from volskin_cli import _atomic
bake = importlib.import_module("volskin_cli.bake")
HUGE = sys.argv[-1]
def stall(path, options):
    with _atomic.atomic_outputs([_atomic.Path(sys.argv[3])]) as (temp,):
        temp.write_text("partial")
        print("native", flush=True)
        started = time.monotonic()
        Usd.Stage.Open(HUGE)  # seconds in C++ (it lets other threads run meanwhile)
        print(f"native call returned after {time.monotonic() - started:.1f} s", flush=True)
bake.read_scene = stall
"""


@pytest.fixture(scope="module")
def huge_layer(tmp_path_factory):
    path = tmp_path_factory.mktemp("huge") / "huge.usda"
    path.write_text('#usda 1.0\n\ndef "A"\n{\n    custom float[] a = ['
                    + "0.5, " * 3_000_000 + "0.5]\n}\n")
    return path


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_during_a_long_native_call_exits_promptly_and_cleanly(signum, code, tmp_path,
                                                                    huge_layer):
    """Usd.Stage.Open of a huge layer runs for seconds in C++; the signal must not wait for it.
    (Calls that hold the GIL, such as Sdf.Layer.Export, still delay it until they return.)"""
    out = tmp_path / "o.usdc"
    script = f"import sys\n{NATIVE_STALL}\nsys.argv = ['volskin', *sys.argv[1:-1]]\n" \
             "from volskin_cli.cli import main\nmain()\n"
    process = subprocess.Popen([sys.executable, "-c", script, "bake", str(SAMPLES / "elbow.usda"),
                                str(out), "-q", str(huge_layer)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    assert process.stdout.readline() == "native\n"
    time.sleep(0.2)
    sent = time.monotonic()
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=60)
    elapsed = time.monotonic() - sent
    assert process.returncode == code, stderr
    assert "native call returned" not in stdout, f"the signal waited for the call: {stdout}"
    assert elapsed < 2.5, elapsed
    (line,) = stderr.splitlines()
    assert line.startswith("volskin: error: ") and line.endswith("no output was written")
    assert os.listdir(tmp_path) == []


def _catches(pid: int, signum: int) -> bool:
    with open(f"/proc/{pid}/status") as status:
        caught = next(line for line in status if line.startswith("SigCgt:"))
    return bool(int(caught.split()[1], 16) >> (signum - 1) & 1)


def _has_loaded(pid: int, library: str) -> bool:
    with open(f"/proc/{pid}/maps") as maps:
        return library in maps.read()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("signum, code, what", [
    (signal.SIGTERM, 143, "terminated (SIGTERM)"), (signal.SIGINT, 130, "interrupted (SIGINT)")])
def test_signal_during_start_up_keeps_its_exit_code_and_line(signum, code, what, tmp_path):
    """A signal while the command line is still importing (before usd-core is loaded) gets
    the documented code and one line, not a KeyboardInterrupt traceback or a silent death."""
    out = tmp_path / "o.usdc"
    for _attempt in range(5):
        process = subprocess.Popen([sys.executable, "-m", "volskin_cli", "bake",
                                    str(SAMPLES / "elbow.usda"), str(out)],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while process.poll() is None and not _catches(process.pid, signal.SIGTERM):
            time.sleep(0.001)
        early = process.poll() is None and not _has_loaded(process.pid, "libusd")
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=60)
        assert process.returncode == code, stderr
        assert stderr == f"volskin: error: {what}; no output was written\n"
        assert not out.exists()
        if early:
            return
    pytest.fail("the process never handled SIGTERM before loading usd-core")


SIGNAL_WHILE_USD_LOADS = """
import os, signal, sys
SIGNUM = int(sys.argv[1])
class SignalOnImport:  # the first import of pxr.Ar comes from inside usd-core's module loader
    sent = False
    def find_spec(self, name, path=None, target=None):
        if name == "pxr.Ar" and not self.sent:
            SignalOnImport.sent = True
            os.kill(os.getpid(), SIGNUM)
        return None
sys.meta_path.insert(0, SignalOnImport())
sys.argv = ["volskin", *sys.argv[2:]]
from volskin_cli._launch import main
main()
"""


@pytest.mark.parametrize("command, signum, code, what", [
    ("bake", signal.SIGTERM, 143, "terminated (SIGTERM)"),
    ("bake", signal.SIGINT, 130, "interrupted (SIGINT)"),
    ("plan", signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_a_signal_while_usd_core_loads_still_stops_the_run(command, signum, code, what,
                                                          tmp_path):
    """usd-core's module loader turns exceptions of the Python code it runs into warnings: a
    signal raised there was swallowed and the run went on to exit 0. usd-core now loads while
    a signal still ends the process (bake, stitch, prepare, preview); a command that loads it
    later (plan) still ends with the signal's code once it notices."""
    out = tmp_path / "o.usdc"
    args = (["bake", SAMPLES / "elbow.usda", out, "--method", "none"] if command == "bake"
            else ["plan", SAMPLES / "elbow.usda", "--chunk", "5"])
    result = subprocess.run([sys.executable, "-c", SIGNAL_WHILE_USD_LOADS, str(int(signum)),
                             *map(str, args)], capture_output=True, text=True, timeout=120)
    assert result.returncode == code, result.stderr
    assert result.stderr == f"volskin: error: {what}; no output was written\n"
    assert result.stdout == "" and not out.exists() and os.listdir(tmp_path) == []


def test_closed_standard_streams_do_not_break_the_run(tmp_path):
    def close_all():
        for fd in (0, 1, 2):
            os.close(fd)

    for source, code in ((SAMPLES / "elbow.usda", 0), (tmp_path / "missing.usda", 66)):
        result = subprocess.run([sys.executable, "-m", "volskin_cli", "bake", str(source),
                                 str(tmp_path / "o.usda")], preexec_fn=close_all, timeout=120)
        assert result.returncode == code


def test_a_native_crash_report_reaches_the_real_stderr(tmp_path):
    prelude = ("import ctypes, faulthandler, importlib\nfaulthandler.enable()\n"
               "b = importlib.import_module('volskin_cli.bake')\n"
               "b.read_scene = lambda *a: ctypes.string_at(0)\n")
    result = wrapped_cli(prelude, "bake", SAMPLES / "elbow.usda", tmp_path / "o.usda")
    assert result.returncode == -signal.SIGSEGV
    assert "Segmentation fault" in result.stderr
    assert os.listdir(tmp_path) == []


def test_repeated_signals_do_not_cut_the_cleanup_short(tmp_path):
    prelude = ("import importlib, sys, time\nfrom volskin_cli import _atomic\n"
               "b = importlib.import_module('volskin_cli.bake')\n"
               "def stall(*a):\n"
               "    outs = [_atomic.Path(sys.argv[3]).with_name(f'o{i}.usda') for i in range(50)]\n"
               "    with _atomic.atomic_outputs(outs):\n"
               "        print('stalling', flush=True)\n"
               "        time.sleep(60)\n"
               "b.read_scene = stall\n")
    script = f"import sys\n{prelude}\nsys.argv = ['volskin', *sys.argv[1:]]\n" \
             "from volskin_cli.cli import main\nmain()\n"
    process = subprocess.Popen([sys.executable, "-c", script, "bake", str(SAMPLES / "elbow.usda"),
                                str(tmp_path / "o.usda"), "-q"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    assert process.stdout.readline() == "stalling\n"
    for _ in range(20):
        process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr
    assert stderr == "volskin: error: terminated (SIGTERM); no output was written\n"
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("value", ["", "abc", "0", "-2", "1.5"])
def test_a_malformed_thread_count_is_a_usage_error_not_a_crash(value, tmp_path):
    env = {**os.environ, "VOLSKIN_FRAME_WORKERS": value}
    assert run_cli("--help", env=env).returncode == 0
    out = tmp_path / "out.usdc"
    result = run_cli("bake", SAMPLES / "elbow.usda", out, "-q", env=env)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"volskin: error: VOLSKIN_FRAME_WORKERS={value!r}: expected a whole number >= 1 "
        "(or unset it)"]
    assert not out.exists() and not list(tmp_path.iterdir())


def test_thread_counts_never_change_the_bytes(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "VOLSKIN_FRAME_WORKERS"}
    baked = []
    for threads in ("1", "3"):
        out = tmp_path / f"t{threads}.usdc"
        assert run_cli("bake", SAMPLES / "elbow.usda", out, "-q", "--threads", threads,
                       env=env).returncode == 0
        baked.append(out.read_bytes())
    assert baked[0] == baked[1]
    env["VOLSKIN_FRAME_WORKERS"] = "2"
    assert run_cli("bake", SAMPLES / "elbow.usda", tmp_path / "e.usdc", "-q",
                   env=env).returncode == 0
    assert (tmp_path / "e.usdc").read_bytes() == baked[0]
    result = run_cli("bake", SAMPLES / "elbow.usda", tmp_path / "z.usdc", "--threads", "0")
    assert result.returncode == 2 and len(result.stderr.splitlines()) == 1
