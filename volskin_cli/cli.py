"""The ``volskin`` command line: parse, call the library, print, exit. Nothing else lives here."""

from __future__ import annotations

import contextlib
import faulthandler
import math
import os
import re
import signal
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import click

from . import __version__
from ._atomic import abort, defer_signal, final_path, published_paths
from ._crash import report_native_crashes
from ._crash import watching as crash_watcher_installed
from ._memory import default_cap, describe, parse_size
from .bake import (
    DEBUG_COLORS,
    DEFAULT_CORRECTIVE_TOLERANCE,
    GLTF_LAYOUTS,
    LAYOUTS,
    BakeOptions,
    bake,
    check_outputs,
    output_paths,
    prepare,
)
from .config import METHODS, load_settings, preset_names
from .errors import VolskinError
from .farm import FarmOptions, bake_shot
from .farm.cluster import DEFAULT_TIMEOUT
from .frames import MAX_FRAMES, STAGE, FrameSpecError, parse_frames
from .model import MAX_PRIMS
from .options import DIRECTIONS, HOLDS, METRICS, NORMALS, SKINNING
from .report import QC_CHECKS

EXIT_DIFFERENT = 1
EXIT_USAGE = 2
EXIT_QC = 3
EXIT_SOFTWARE = 70
EXIT_OSERR = 71
EXIT_IOERR = 74
EXIT_SIGINT = 130
EXIT_SIGTERM = 143
NATIVE_GRACE = 1.0  # s: a signal not handled by then means native code holds the main thread
MAX_WARNINGS = 10  # distinct captured warnings printed per command
UNWIND_GRACE = 10.0  # s: cleanup after a handled signal may take this long, then we force

EXIT_CODES_HELP = """\b
Exit codes:
  0    success
  1    diff: the caches differ beyond the tolerance
  2    usage error (bad option or frame spec, a prim pattern that matches
       nothing)
  3    bake written, but a --fail-on quality check failed
  64   bad config or preset; a stitch whose OUT is one of its inputs; a malformed
       --scheduler address
  65   bad input data (malformed skin, bad weights, joint index out of range,
       nothing to bake, rig does not match)
  66   input file missing or unreadable, or a USD layer it needs is missing
  69   input needs an unsupported feature (e.g. a required glTF extension); no
       dask scheduler answers at --scheduler's address
  70   internal error (a bug: please report it)
  71   out of memory under the --max-memory cap
  73   cannot create the output (missing folder, permission, OUT equals IN)
  74   I/O error while writing
  75   temporary failure: the dask cluster had no worker for --scheduler-timeout
       (rerun with --skip-existing)
  130  interrupted (SIGINT); 143 terminated (SIGTERM)
"""


class Progress:
    """A bar on stderr when it is a terminal, else ``ALF_PROGRESS nn%`` lines on stdout.

    With ``stdout_taken`` (the JSON report goes to stdout) no lines are printed there. A step
    that is not a frame (writing the output, after 100 %) is one ``volskin: writing OUT...``
    line on stderr, in every mode but ``none``. ``quiet`` silences the bar and the steps only:
    a farm reads the lines on stdout when it is not a terminal.
    """

    def __init__(self, mode: str, *, stdout_taken: bool = False, quiet: bool = False):
        if mode == "auto" and quiet:
            mode = "none" if sys.stdout.isatty() else "lines"
        elif mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "lines"
        if mode == "bar" and quiet:
            mode = "none"
        self.steps = mode != "none" and not quiet
        self.mode = "none" if mode == "lines" and stdout_taken else mode
        self.last = -1

    def begin(self, step: str) -> None:
        """A step that is not a frame begins (``writing OUT``): one line on the real stderr
        (library work has fd 2 captured)."""
        if self.steps:
            os.write(_terminal_stderr, f"volskin: {' '.join(step.split())}...\n".encode())

    def __call__(self, done: int, total: int) -> None:
        percent = 100 * done // max(total, 1)
        if self.mode == "bar":  # to the terminal itself: library work has stderr captured
            width = 30
            filled = width * done // max(total, 1)
            bar = (f"\r[{'#' * filled}{'.' * (width - filled)}] {percent:3d}% "
                   f"{done}/{total} frames{chr(10) if done == total else ''}")
            os.write(_terminal_stderr, bar.encode())
        elif self.mode == "lines" and percent != self.last:
            sys.stdout.write(f"ALF_PROGRESS {percent}%\n")
            sys.stdout.flush()
        self.last = percent


class Interrupted(BaseException):
    """SIGINT, raised where the process is so that temporary files are cleaned up (our own
    class, not KeyboardInterrupt, so that click never turns it into 'Aborted!')."""


class Terminated(BaseException):
    """SIGTERM, raised where the process is so that temporary files are cleaned up."""


_SIGNALS = {signal.SIGINT: (Interrupted, EXIT_SIGINT, "interrupted (SIGINT)"),
            signal.SIGTERM: (Terminated, EXIT_SIGTERM, "terminated (SIGTERM)")}
_handled_signals = 0  # how many signals the Python-level handler has seen
_raised = False  # one signal is unwinding the process: later ones must not cut its cleanup
_reported = False  # the process's one error line is out
_pending: int | None = None  # the signal raised, even where native code swallowed the raise
_terminal_stderr = 2  # the real stderr while library work writes fd 2 into a capture file


def _on_signal(signum, frame):  # noqa: ARG001 - signal handler signature
    global _handled_signals, _raised, _pending
    _handled_signals += 1
    if _raised or defer_signal(signum):  # a publish under way re-raises it once complete
        return
    _raised = True
    # The raise can land in Python code that native code runs and whose exceptions it turns
    # into warnings (usd-core's module loader, while ``pxr`` loads): ``_pending`` still says.
    _pending = signum
    raise _SIGNALS[signum][0]


def _stop_if_signalled() -> None:
    """End with the signal's line and code if one was raised, also when it was swallowed."""
    if _pending is not None:
        _fail(_signal_message(_pending), _SIGNALS[_pending][1])


def _signal_message(signum: int) -> str:
    written = published_paths()
    what = _SIGNALS[signum][2]
    if written:
        return f"{what} after writing {', '.join(map(str, written))}"
    return f"{what}; no output was written"


def _install_signal_handling() -> None:
    """Python runs signal handlers only between bytecodes, so a signal that lands while the
    main thread is inside a long native call (a USD parse or export) would wait for it. The
    C-level handler also writes the signal number to a wakeup pipe: a watcher thread sees it,
    and if the Python handler has not run within NATIVE_GRACE (or the process has not ended
    within UNWIND_GRACE after it did) it removes every temporary file (waiting for a publish
    under way, forbidding new ones), prints the one line and exits with the signal's code.
    The watcher needs the GIL: native calls that release it (``Usd.Stage.Open``) are cut
    short; those that hold it (``Sdf.Layer.Export``) delay the exit until they return."""
    global _terminal_stderr
    for fd in (0, 1, 2):  # a closed standard fd would be reused by our pipe or capture file
        try:
            os.fstat(fd)
        except OSError:
            os.open(os.devnull, os.O_RDWR)  # the lowest free number: this one
    sys.stdout = sys.stdout or open(1, "w", closefd=False)  # noqa: SIM115 - for the process
    sys.stderr = sys.stderr or open(2, "w", closefd=False)  # noqa: SIM115
    _terminal_stderr = os.dup(2)
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)
    signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
    for signum in _SIGNALS:
        signal.signal(signum, _on_signal)
    threading.Thread(target=_watch_signals, args=(read_end,), daemon=True,
                     name="volskin-signals").start()


def _watch_signals(read_end: int) -> None:
    received = 0
    while True:
        for signum in os.read(read_end, 64):
            if signum not in _SIGNALS:
                continue
            received += 1
            deadline = time.monotonic() + NATIVE_GRACE
            while _handled_signals < received and time.monotonic() < deadline:
                time.sleep(0.02)
            if _handled_signals < received:
                _force_exit(signum)
            timer = threading.Timer(UNWIND_GRACE, _force_exit, (signum,))
            timer.daemon = True
            timer.start()


def _force_exit(signum: int) -> None:
    abort()
    if not _reported:  # the one line, unless the unwinding already printed it
        os.write(_terminal_stderr, f"volskin: error: {_signal_message(signum)}\n".encode())
    os._exit(_SIGNALS[signum][1])


def _frames(ctx, param, value):
    if value is None:
        return None
    if value.strip() == STAGE:
        return STAGE
    try:
        return parse_frames(value, ctx.params.get("max_frames") or MAX_FRAMES)
    except FrameSpecError as error:
        raise click.BadParameter(str(error)) from None


def _checks(ctx, param, value):
    if value is None:
        return ()
    checks = tuple(dict.fromkeys(c.strip() for c in value.split(",")))
    unknown = [c for c in checks if c not in QC_CHECKS]
    if unknown:
        raise click.BadParameter(f"unknown check {unknown[0]!r} (expected a comma list of "
                                 f"{', '.join(QC_CHECKS)})")
    return checks


class _FiniteFps(click.ParamType):
    """A positive, finite frame rate (``inf`` and ``nan`` are usage errors, not input errors)."""

    name = "FPS"

    def convert(self, value, param, ctx):
        try:
            fps = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(fps) or fps <= 0:
            self.fail(f"{value!r} is not a positive finite number", param, ctx)
        return fps


FPS = _FiniteFps()


class _Tolerance(click.ParamType):
    """A finite number >= 0 (``nan`` and ``inf`` would make every comparison pass or fail)."""

    name = "FLOAT"

    def convert(self, value, param, ctx):
        try:
            tolerance = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(tolerance) or tolerance < 0:
            self.fail(f"{value!r} is not a finite number >= 0", param, ctx)
        return tolerance


TOLERANCE = _Tolerance()


class _Size(click.ParamType):
    """A memory size like 512M or 16G, or ``none``."""

    name = "SIZE"

    def convert(self, value, param, ctx):
        if not isinstance(value, str):
            return value
        try:
            return parse_size(value)
        except ValueError as error:
            self.fail(str(error), param, ctx)


_memory_cap = default_cap()  # what the command runs under, named in the out-of-memory line


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="volskin")
def cli() -> None:
    """volskin: constant-volume skinning for USD and glTF characters.

    Skins every frame of a character with the native UsdSkel kernel, corrects each frame so
    that each connected piece (shell) of a mesh keeps its rest volume exactly, the volume
    steered back into the joint zones that lost it, and writes per-frame point caches.
    Single joint zones may still end above or below their own rest volume (--hold each
    holds every zone instead).
    """


def settings_options(command=None, *, frames: bool = True):
    """Options shared by ``bake``, ``prepare`` and ``preview``: presets, configs, overrides.
    ``frames=False`` (``prepare``, whose precompute depends on the rest pose only) leaves
    ``--frames`` out of the help; given anyway, it is the usage error that says why."""
    if command is None:
        return lambda command: settings_options(command, frames=frames)
    options = [
        click.option("--preset", metavar="NAME",
                     help=f"Named preset from configs/: {', '.join(preset_names())} "
                          "(default: default)."),
        click.option("--config", "config_path", type=click.Path(path_type=Path, dir_okay=False),
                     metavar="FILE.toml", help="TOML config; it can set every option, and "
                                               "command-line flags override it."),
        click.option("--method", type=click.Choice(METHODS),
                     help="Volume correction: local (the volume goes back in the joint zones "
                          "that lost it, the default), global (spread over the whole mesh) or "
                          "none (plain skinning, identical to UsdSkel.BakeSkinning)."),
        click.option("--hold", type=click.Choice(HOLDS),
                     help="What stays exact: shells (the default: each connected piece of the "
                          "mesh keeps its volume, put back in the joint zones that lost it) or "
                          "each (every joint zone keeps its own volume)."),
        click.option("--direction", type=click.Choice(DIRECTIONS),
                     help="Where points move: along skinned normals (default, Newton to "
                          "machine precision) or along the root frame's axes (exact 3-step)."),
        click.option("--skinning", type=click.Choice(SKINNING),
                     help="Skinning under the correction: auto (the default: hybrid when "
                          "correcting; the prim's own method with --method none), input "
                          "(skel:skinningMethod; glTF is linear), lbs, dqs, or hybrid (linear "
                          "where joints bend, dual quaternions where they twist, so a twisted "
                          "limb stays round)."),
        click.option("--normals", type=click.Choice(NORMALS),
                     help="Authored normals: follow (the default: turned with the corrected "
                          "surface) or skinned (as UsdSkel.BakeSkinning skins them). Prims "
                          "without authored normals get none."),
        click.option("--metric", type=click.Choice(METRICS),
                     help="area (default: resolution-independent) or uniform (plain norm)."),
        click.option("--smoothing", type=click.IntRange(min=0), metavar="N",
                     help="Laplacian passes on the direction fields (the result stays exact)."),
        click.option("--animation", metavar="NAME|INDEX",
                     help="glTF: the animation to bake, by name or index (default: the first)."),
        click.option("--fps", type=FPS,
                     help="glTF: frames per second to sample the animation at (default 24)."),
        click.option("--weights", type=click.Choice(["normalize", "keep"]),
                     help="glTF: renormalise skin weights that do not sum to 1 (default, with a "
                          "warning), or keep them as stored."),
        click.option("--frames", callback=_frames, metavar="SPEC", hidden=not frames,
                     help="Frames to bake: 1001-1100, 1-100x2, 1-10y3, 1,5,9 and comma-joined "
                          "combinations, or 'stage' for the stage's whole frames. Default: the "
                          "times UsdSkel.BakeSkinning would bake (every time sample that drives "
                          "the skinning, plus the stage's frames between them); for glTF, the "
                          "animation's range at --fps."),
        click.option("--prims", multiple=True, metavar="PATTERN",
                     help="Bake only the skinned and rigid prims whose path, or an ancestor's "
                          "(a SkelRoot), matches this fnmatch pattern; repeatable. glTF prims "
                          "are named /<scene>/<node>/<mesh>_p<k>, as the report lists them."),
        click.option("--max-frames", type=click.IntRange(min=1), default=MAX_FRAMES,
                     show_default=True, is_eager=True, metavar="N",
                     help="Refuse to bake more frames than this (requested or default)."),
        click.option("--max-prims", type=click.IntRange(min=1), default=MAX_PRIMS,
                     show_default=True, metavar="N",
                     help="Refuse to bake more prims than this (skinned meshes, one per glTF "
                          "primitive, and rigid prims; counted after --prims)."),
        click.option("--max-memory", type=_Size(), default=_memory_cap, metavar="SIZE",
                     help="Refuse an input that takes more memory than this to decode (or an "
                          "output to write), e.g. 16G, or none (default: 80% of physical "
                          "memory): a corrupt or hostile file fails cleanly instead of the "
                          "machine."),
        click.option("--allow-missing-layers", is_flag=True,
                     help="USD: bake even when a sublayer, reference or payload is missing "
                          "(with a warning) instead of refusing the input."),
        click.option("--allow-outside-assets", is_flag=True,
                     help="glTF: let buffer and image URIs name files outside the asset's "
                          "folder (absolute paths, '..', symlinks); refused by default."),
        click.option("--threads", type=click.IntRange(min=1), metavar="N",
                     help="Corrected frames solved in parallel (default: "
                          "$VOLSKIN_FRAME_WORKERS, else up to 4); the result never depends on "
                          "it."),
        click.option("--debug", is_flag=True, help="Show tracebacks for internal errors."),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def _options(preset, config_path, method, skinning, normals, hold, direction, metric,
             smoothing, animation, fps, weights, frames, max_frames, allow_missing_layers,
             allow_outside_assets, max_memory, prims, **extra) -> BakeOptions:
    global _memory_cap
    _memory_cap = max_memory
    settings = load_settings(preset=preset, config=config_path)
    flags = {"method": method, "skinning": skinning, "normals": normals, "hold": hold,
             "direction": direction, "metric": metric,
             "smoothing": smoothing, "fps": fps, "weights": weights}
    settings = replace(settings, **{k: v for k, v in flags.items() if v is not None})
    if animation is not None and animation.isdigit():
        animation = int(animation)
    return BakeOptions(settings=settings, frames=frames, animation=animation,
                       max_frames=max_frames, allow_missing_layers=allow_missing_layers,
                       allow_outside_assets=allow_outside_assets, max_memory=max_memory,
                       prims=prims, **extra)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@settings_options
@click.option("--rig", "rig_path", type=click.Path(path_type=Path, dir_okay=False),
              metavar="RIG", help="Use the precompute written by 'volskin prepare' (refused if "
                                  "it does not match SOURCE).")
@click.option("--debug-colors", type=click.Choice(DEBUG_COLORS),
              help="Also write primvars:displayColor: region colours or a γ heat map.")
@click.option("--progress", "progress_mode", type=click.Choice(["auto", "bar", "lines", "none"]),
              default="auto", show_default=True,
              help="auto: a bar on stderr in a terminal, otherwise 'ALF_PROGRESS nn%' lines on "
                   "stdout for render farms.")
@click.option("--report", "report_path", type=click.Path(path_type=Path, dir_okay=False),
              metavar="FILE.json", help="Write a machine-readable JSON report ('-' for stdout).")
@click.option("--layout", type=click.Choice(LAYOUTS), default="flatten", show_default=True,
              help="USD output: flatten (a stand-alone file: the cache composed over the "
                   "input, flattened) or over (a thin cache layer of overs with the input as a "
                   "relative sublayer; USD input only).")
@click.option("--chunk", type=click.IntRange(min=1), metavar="N",
              help="Bake N frames at a time into chunk clip layers TARGET-STEM.####-####.EXT "
                   "beside TARGET, then stitch them into TARGET (memory stays flat in the "
                   "frame count). A template TARGET (NAME.####.EXT per frame, "
                   "NAME.####-####.EXT per chunk) writes the chunks only.")
@click.option("--skip-existing", is_flag=True,
              help="Leave an output or chunk alone when it exists and records the same input "
                   "bytes, settings and volskin version (a chunk also holding what its content "
                   "hash says); otherwise bake it. Up-to-date work ends at once, with one line.")
@click.option("--scheduler", metavar="ADDRESS",
              help="Bake the chunks on a dask.distributed cluster: tcp://host:8786, or local "
                   "/ local:N for a LocalCluster of N processes (at most one per CPU); needs "
                   "--chunk or a chunk template, and the dask extra (from a checkout: pip "
                   "install '.[dask]'). The workers must see the input and output at the same "
                   "(absolute) paths.")
@click.option("--scheduler-timeout", type=click.FloatRange(min=0, min_open=True),
              default=DEFAULT_TIMEOUT, show_default=True, metavar="SECONDS",
              help="With --scheduler: stop (exit 75) when the cluster has had no worker for "
                   "this long, naming the chunks written.")
@click.option("--report-stable", is_flag=True,
              help="Leave out of the report what differs between identical runs (wall-clock "
                   "seconds; the target's folder), so golden reports compare equal.")
@click.option("--report-frames", is_flag=True,
              help="Keep every frame's diagnostics in the report (per held volume and zone); "
                   "by default a mesh keeps the worst of each figure and the frames where a "
                   "check fired.")
@click.option("--fail-on", "fail_on", callback=_checks, metavar="CHECKS",
              help="Comma list of flips, unconverged, uncorrected, harm: exit 3 (after "
                   "writing the output and report) when the bake flipped faces against the "
                   "skinned surface, left frames unconverged, left constraints or meshes "
                   "uncorrected, or passed a look check's limit (harm: spike, pop, flips "
                   "against plain skinning).")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress bar, steps or summary. Warnings and errors still go to "
                   "stderr, and 'ALF_PROGRESS nn%' lines to stdout when it is not a terminal "
                   "(a farm task's log); --progress none drops those too.")
@click.option("--gltf-layout", type=click.Choice(GLTF_LAYOUTS), default="cache",
              show_default=True,
              help="glTF output: cache (unskinned, a morph target per frame, exact) or "
                   "correctives (glTF input only: still skinned with its clips, plus a few "
                   "corrective morph targets for game engines).")
@click.option("--corrective-tolerance", type=click.FloatRange(min=0, max=1),
              default=DEFAULT_CORRECTIVE_TOLERANCE, show_default=True, metavar="TOL",
              help="correctives: largest error allowed per point, relative to the bounding-box "
                   "diagonal; it chooses how many targets are written.")
@click.option("--keep-source-animation", is_flag=True,
              help="glTF cache from glTF: keep the source's joints and clips (after the cache's "
                   "animation 0, without channels that would move the cache).")
def bake_command(source: Path, target: Path, rig_path, debug_colors, layout: str,
                 chunk: int | None, skip_existing: bool, scheduler: str | None,
                 scheduler_timeout: float,
                 progress_mode: str, report_path: Path | None, report_stable: bool,
                 report_frames: bool,
                 fail_on: tuple[str, ...], quiet: bool, debug: bool, gltf_layout: str,
                 corrective_tolerance: float, keep_source_animation: bool,
                 **settings) -> None:
    """Bake SOURCE (USD or glTF) into a point cache TARGET (.usda, .usdc, .usd, .glb, .gltf).

    Every frame is skinned with the native UsdSkel kernel, then corrected so that each
    connected piece of a mesh keeps its rest volume exactly, put back in the joint zones that
    lost it. The output is written to a temporary file beside TARGET and renamed into place
    only when the whole bake succeeded; SOURCE is never modified.
    """
    options = _run(lambda: _options(**settings, rig=rig_path, debug_colors=debug_colors,
                                    gltf_layout=gltf_layout,
                                    corrective_tolerance=corrective_tolerance,
                                    keep_source_animation=keep_source_animation,
                                    report_frames=report_frames,
                                    layout=layout), debug)
    farm = _run(lambda: FarmOptions(chunk=chunk, skip_existing=skip_existing,
                                    scheduler=scheduler, scheduler_timeout=scheduler_timeout),
                debug)
    to_stdout = report_path == Path("-")
    if report_path is not None and not to_stdout:
        _run(lambda: check_outputs([report_path], [source, *output_paths(target)]), debug)
    progress = None if progress_mode == "none" \
        else Progress(progress_mode, stdout_taken=to_stdout, quiet=quiet)
    if farm.applies_to(target):
        report = _run(lambda: bake_shot(source, target, options, farm, progress=progress),
                      debug)
    else:
        report = _run(lambda: bake(source, target, options, progress=progress), debug)
    report.warnings[:] = dict.fromkeys([*report.warnings, *_take_warnings()])
    if report_path is not None:
        _run(lambda: _write_report(report_path, report.to_json(stable=report_stable)), debug)
    _print_warnings(report.warnings)  # -q silences the summary, never a warning
    if not quiet:
        click.echo(report.summary_line(), err=True)
    failures = report.qc_failures(fail_on)
    if failures:
        _fail(f"{target}: quality check failed (--fail-on): {', '.join(failures)}; the output "
              "was written", EXIT_QC)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("rig", type=click.Path(path_type=Path, dir_okay=False))
@settings_options(frames=False)
@click.option("-q", "--quiet", is_flag=True,
              help="No summary; warnings and errors still go to stderr.")
def prepare_command(source: Path, rig: Path, quiet: bool, debug: bool, **settings) -> None:
    """Precompute SOURCE's segmentation, γ maps and rest volumes into RIG, once for a farm.

    'volskin bake --rig RIG' then skips the precompute and refuses a RIG that does not match.
    """
    options = _run(lambda: _options(**settings), debug)
    fingerprints = _run(lambda: prepare(source, rig, options), debug)
    _print_warnings(_take_warnings())
    if not quiet:
        click.echo(f"volskin: prepared {len(fingerprints)} mesh(es) -> {rig}", err=True)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--frame", "frame", type=float, required=True, help="The frame to show.")
@click.option("--out", "out", type=click.Path(path_type=Path, dir_okay=False), required=True,
              metavar="PREVIEW.png", help="Where to write the picture.")
@click.option("--mesh", "mesh", metavar="PRIM_PATH",
              help="The mesh to show, by prim path, last name or fnmatch pattern "
                   "(default: the first skinned polygon mesh); one that names no mesh is a "
                   "usage error, as --prims matching nothing is.")
@click.option("--view", "view", type=click.Choice(["auto", "front", "side", "top"]),
              default="auto", show_default=True,
              help="Camera direction; every view frames the part the correction moved. auto "
                   "looks across that part's plane; front, side and top keep the up axis up. "
                   "front faces the mesh's front: the narrower side of its rest shape, where "
                   "its feet point (else the format's front, +Z or USD Z-up's -Y); side is at "
                   "right angles.")
@click.option("-q", "--quiet", is_flag=True, help="No summary; warnings and errors only.")
@settings_options
def preview_command(source: Path, frame: float, out: Path, mesh: str | None, view: str,
                    quiet: bool, debug: bool, **settings) -> None:
    """Picture plain skinning beside the corrected result at FRAME, shaded and framed on the
    part the correction moved, with the displacement along the normal, the joint zones and
    their volumes over the frames. Needs matplotlib: the preview extra (from a checkout: pip
    install '.[preview]')."""
    from .preview import preview

    options = _run(lambda: _options(**settings), debug)
    shown = _run(lambda: preview(source, frame, out, options, mesh=mesh, view=view), debug)
    _print_warnings([*shown.warnings, *_take_warnings()])
    if not quiet:
        click.echo(f"volskin: previewed {shown.prim_path} at frame {shown.time:g} ({view} "
                   f"view) -> {out}", err=True)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("a", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("b", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--atol", type=TOLERANCE, default=0.0, show_default=True,
              help="Absolute tolerance per component (a finite number >= 0).")
@click.option("--rtol", type=TOLERANCE, default=0.0, show_default=True,
              help="Relative tolerance per component, of B's value (|a - b| <= atol + "
                   "rtol * |b|; a finite number >= 0).")
@click.option("--primvars", is_flag=True,
              help="Also compare primvars (by default their differences are listed apart: "
                   "they are the schema around the cache, e.g. the skel: primvars "
                   "UsdSkel.BakeSkinning keeps and volskin drops).")
@click.option("--json", "as_json", is_flag=True, help="Print the comparison as JSON on stdout.")
@click.option("--debug", is_flag=True, help="Show tracebacks for internal errors.")
def diff_command(a: Path, b: Path, atol: float, rtol: float, primvars: bool, as_json: bool,
                 debug: bool) -> None:
    """Compare the point caches A and B (USD or glTF, any mix) per prim and time sample:
    points, normals, extents, rigid transforms and topology (and with --primvars, primvars).
    Prints each prim's worst frame, point and error, and the primvars that differ apart;
    exits 0 when every value agrees within the tolerance (exact by default) and 1 otherwise.
    The same value at the same place agrees, NaN included."""
    import json

    from .diff import diff_caches
    from .formats import read_cache

    result = _run(lambda: diff_caches(read_cache(a), read_cache(b), atol=atol, rtol=rtol,
                                      primvars=primvars), debug)
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
    else:
        for line in result.lines():
            click.echo(line)
    if not result.within:
        sys.exit(EXIT_DIFFERENT)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--chunk", type=click.IntRange(min=1), required=True, metavar="N",
              help="Frames per chunk task.")
@click.option("--frames", callback=_frames, metavar="SPEC",
              help="Frames to plan, as for 'bake' (default: the frames 'bake' would bake).")
@click.option("--prims", multiple=True, metavar="PATTERN", help="As for 'bake'.")
@click.option("--animation", metavar="NAME|INDEX", help="glTF: the animation, as for 'bake'.")
@click.option("--fps", type=FPS, help="glTF: frames per second, as for 'bake'.")
@click.option("--max-frames", type=click.IntRange(min=1), default=MAX_FRAMES,
              show_default=True, is_eager=True, metavar="N", help="As for 'bake'.")
@click.option("--max-prims", type=click.IntRange(min=1), default=MAX_PRIMS,
              show_default=True, metavar="N", help="As for 'bake'.")
@click.option("--allow-missing-layers", is_flag=True, help="As for 'bake'.")
@click.option("--out", "out", type=click.Path(path_type=Path, dir_okay=False), metavar="OUT",
              help="The shot's stage (.usd, .usda, .usdc): --json then also prints the job, "
                   "each chunk task (name, frames, output OUT-STEM.####-####.EXT, command "
                   "line) and the stitch task into OUT with the tasks it depends on.")
@click.option("--layout", type=click.Choice(LAYOUTS), default="flatten", show_default=True,
              help="With --out: the stitch task's --layout.")
@click.option("--json", "as_json", is_flag=True,
              help="Print prims, time range, frame count and chunks (and, with --out, the "
                   "tasks) as JSON.")
@click.option("--debug", is_flag=True, help="Show tracebacks for internal errors.")
@click.argument("bake_args", nargs=-1, type=click.UNPROCESSED, metavar="[-- BAKE_OPTION...]")
def plan_command(source: Path, chunk: int, frames, prims, animation, fps, max_frames: int,
                 max_prims: int, allow_missing_layers: bool, out: Path | None, layout: str,
                 as_json: bool, debug: bool, bake_args: tuple[str, ...]) -> None:
    """Print the frame spec of each chunk task of a bake of SOURCE, one per line, for a farm
    submitter ('volskin bake --frames SPEC' per task), without baking: only the time codes
    are read. With --out OUT --json, the whole job as data: every chunk task's command line
    (with the BAKE_OPTIONs after '--', e.g. -- --preset organic --rig body.rig) and the stitch
    task that depends on them."""
    import json

    from .farm.plan import plan

    given = [*(word for pattern in prims for word in ("--prims", pattern)),
             *(["--animation", animation] if animation is not None else []),
             *(["--fps", f"{fps:g}"] if fps is not None else []),
             *(["--max-frames", str(max_frames)] if max_frames != MAX_FRAMES else []),
             *(["--max-prims", str(max_prims)] if max_prims != MAX_PRIMS else []),
             *(["--allow-missing-layers"] if allow_missing_layers else [])]
    _check_bake_args(source, out, bake_args)

    def work():
        settings = load_settings() if fps is None else replace(load_settings(), fps=fps)
        index = int(animation) if animation is not None and animation.isdigit() else animation
        options = BakeOptions(settings=settings, frames=frames, animation=index,
                              max_frames=max_frames, max_prims=max_prims, prims=prims,
                              allow_missing_layers=allow_missing_layers)
        return plan(source, chunk, options, out=out, layout=layout,
                    bake_args=(*given, *bake_args))

    result = _run(work, debug)
    _print_warnings([*result.warnings, *_take_warnings()])
    if as_json:
        click.echo(json.dumps(result.to_dict(), indent=2))
    else:
        for spec in result.chunks:
            click.echo(spec)


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("chunks", nargs=-1)
@click.option("--layout", type=click.Choice(LAYOUTS), default="flatten", show_default=True,
              help="The stitched stage's base: flatten (the input flattened once into "
                   "TARGET-STEM.base.EXT) or over (the input itself, as a relative sublayer).")
@click.option("--frames", callback=_frames, metavar="SPEC",
              help="The frames the chunks must hold together, no fewer and no more (default: "
                   "those a bake of their input with their settings bakes; 'stage' for the "
                   "stage's whole frames).")
@click.option("--verify", is_flag=True,
              help="Stitch nothing: check that the published TARGET still is what was "
                   "stitched (its layers and every chunk hold what their hashes recorded).")
@click.option("--debug", is_flag=True, help="Show tracebacks for internal errors.")
@click.option("-q", "--quiet", is_flag=True,
              help="No summary; warnings and errors still go to stderr.")
def stitch_command(target: Path, chunks: tuple[str, ...], layout: str, frames, verify: bool,
                   debug: bool, quiet: bool) -> None:
    """Stitch chunk clip layers into TARGET, laid out as UsdUtils.StitchClips lays them out.

    CHUNKS are files, globs ('shot.*.usdc') or a name template ('shot.####-####.usdc', one #
    per digit). Writes TARGET (the clip-set root layer) and, named after their content,
    TARGET-STEM.topology.*.EXT, TARGET-STEM.manifest.*.EXT (and .base.*.EXT); every chunk must
    come from the same input, settings and volskin version, from an input that still has those
    bytes, with frames of its own, and hold what its content hash says, and together they must
    hold the expected frames (--frames). 'stitch --verify TARGET' re-checks a published shot.
    """
    from .farm.stitch import stitch, verify_shot

    if verify:
        if chunks:
            _fail("stitch --verify TARGET takes no CHUNKS: the stage records them (see "
                  "'volskin stitch --help')", EXIT_USAGE)
        done = _run(lambda: verify_shot(target), debug)
        _print_warnings(_take_warnings())
        if not quiet:
            click.echo(f"volskin: verified {target}: {done['chunks']} chunk(s), "
                       f"{done['frames']} frame(s), every layer as recorded", err=True)
        return
    if not chunks:
        _fail("missing argument 'CHUNKS...' (see 'volskin stitch --help')", EXIT_USAGE)
    done = _run(lambda: stitch(target, chunks, layout=layout, frames=frames), debug)
    _print_warnings(_take_warnings())
    if not quiet:
        click.echo(f"volskin: stitched {done['chunks']} chunk(s), {done['frames']} frame(s) "
                   f"-> {target}", err=True)


_PLAN_OWNS = ("--frames", "--prims", "--animation", "--fps", "--max-frames", "--max-prims",
              "--allow-missing-layers", "--chunk", "--scheduler", "--scheduler-timeout",
              "--skip-existing", "--layout")


def _check_bake_args(source: Path, out: Path | None, bake_args: tuple[str, ...]) -> None:
    """The words ``plan`` adds to every chunk task: bake options (parsed as 'bake' parses
    them, so a typo fails now, not on the farm), none that the plan itself decides."""
    if not bake_args:
        return
    if out is None:
        _fail("options after '--' go into the chunk tasks' command lines: give --out OUT (see "
              "'volskin plan --help')", EXIT_USAGE)
    owned = [word for word in bake_args if word.split("=")[0] in _PLAN_OWNS]
    if owned:
        _fail(f"{owned[0].split('=')[0]} after '--': the plan decides it (give it to 'volskin "
              "plan' itself; see 'volskin plan --help')", EXIT_USAGE)
    try:
        bake_command.make_context("bake", [str(source), str(out), *bake_args])
    except click.UsageError as error:
        _fail(f"after '--': {error.format_message().rstrip('.')} (see 'volskin bake --help')",
              EXIT_USAGE)


for _name, _command in (("bake", bake_command), ("stitch", stitch_command),
                       ("prepare", prepare_command), ("preview", preview_command),
                       ("diff", diff_command), ("plan", plan_command)):
    click.version_option(__version__, prog_name="volskin")(_command)  # volskin bake --version
    cli.add_command(_command, name=_name)


def _write_report(path: Path, text: str) -> None:
    if path == Path("-"):
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    from ._atomic import atomic_outputs

    with atomic_outputs([path]) as (temporary,):
        temporary.write_text(text)


def _run(work, debug: bool):
    """Run library work, turning every failure into one stderr line and an exit code; a
    signal received meanwhile wins over whatever the work did then."""
    try:
        with _captured_stderr(debug):
            result = work()
    except BaseException:
        _stop_if_signalled()
        _report(debug)
    _stop_if_signalled()
    return result


def _report(debug: bool) -> None:
    """Turn the exception being handled into one stderr line and an exit code."""
    try:
        raise
    except VolskinError as error:
        _fail(str(error), error.exit_code)
    except (KeyboardInterrupt, Interrupted):
        _fail(_signal_message(signal.SIGINT), EXIT_SIGINT)
    except Terminated:
        _fail(_signal_message(signal.SIGTERM), EXIT_SIGTERM)
    except MemoryError as error:
        if debug:
            raise
        detail = f" ({error})" if str(error) else ""
        _fail(f"out of memory{detail}: more than the memory cap ({describe(_memory_cap)}; "
              "--max-memory raises it)", EXIT_OSERR)
    except OSError as error:
        if debug:
            raise
        where = error.filename or ""
        if where and isinstance(where, (str, os.PathLike)):
            where = final_path(where)  # name the output, not its temporary
        _fail(f"{where}: {error.strerror or error}".lstrip(": "), EXIT_IOERR)
    except Exception as error:  # noqa: BLE001 - the last line of defence for farm logs
        if debug:
            raise
        _fail(f"internal error: {type(error).__name__}: {error} (rerun with --debug)",
              EXIT_SOFTWARE)


_POINTER = re.compile(r"\s*<0x[0-9a-fA-F]+>")
_captured: dict[str, int] = {}  # warning text -> how often it came, in the order noted
_TF_DIAGNOSTIC = re.compile(r"^\s*[\w ]*(?:Warning|Error|Status)(?: \(secondary thread\))?: "
                            r"in .*? at line \d+ of .*? -- (?P<message>.*)$")


@contextlib.contextmanager
def _captured_stderr(debug: bool) -> Iterator[None]:
    """Collect what native code (USD's Tf diagnostics) writes to fd 2 and Python warnings
    (numpy's RuntimeWarnings) during library work, to be printed as deduplicated one-line
    ``volskin: warning:`` lines. With ``--debug`` they go straight to stderr. A crash report
    (``faulthandler``, when enabled) still goes to the real stderr."""
    if debug:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    crash_report = faulthandler.is_enabled() and not crash_watcher_installed()
    with tempfile.TemporaryFile() as capture, warnings.catch_warnings(record=True) as caught:
        os.dup2(capture.fileno(), 2)
        if crash_report:
            faulthandler.enable(file=saved, all_threads=True)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            if crash_report:
                faulthandler.enable(file=sys.stderr, all_threads=True)
            os.close(saved)
            capture.seek(0)
            for diagnostic in _in_stable_order(capture.read().decode(errors="replace")):
                for text in diagnostic:
                    _note(text)
            for warning in caught:
                _note(_warning_text(f"{warning.category.__name__}: {warning.message}"))


def _in_stable_order(text: str) -> list[list[str]]:
    """The captured native output as diagnostics (a Tf line with the lines that follow it),
    each line as it is noted, sorted by that text: USD composes on many threads, so the same
    stage reports the same warnings in a different order from run to run (from the main thread
    or a worker, at other addresses), and a report must not."""
    diagnostics: list[list[str]] = []
    for line in text.splitlines():
        match = _TF_DIAGNOSTIC.match(line)
        noted = _warning_text(f"USD: {match['message']}" if match else line)
        if match or not diagnostics:
            diagnostics.append([noted])
        else:
            diagnostics[-1].append(noted)
    return sorted(diagnostics)


def _warning_text(text: str) -> str:
    return " ".join(_POINTER.sub("", text).split())  # addresses differ between repeats


def _note(text: str) -> None:
    if text:
        _captured[text] = _captured.get(text, 0) + 1


def _take_warnings() -> list[str]:
    """The captured warnings so far, each once (with how often it repeated), at most
    MAX_WARNINGS of them (a per-point diagnostic can come thousands of times), and forget."""
    taken = [text if count == 1 else f"{text} (repeated {count} times)"
             for text, count in _captured.items()]
    _captured.clear()
    if len(taken) > MAX_WARNINGS:
        more = len(taken) - MAX_WARNINGS + 1
        taken[MAX_WARNINGS - 1:] = [f"{more} more distinct warnings not shown (--debug shows "
                                    "them all)"]
    return taken


def _print_warnings(texts: list[str]) -> None:
    for text in dict.fromkeys(texts):
        click.echo(f"volskin: warning: {' '.join(text.split())}", err=True)


def _fail(message: str, code: int):
    global _raised, _reported
    _raised = True  # the process is ending: a signal now must not cut this line short
    _reported = True
    click.echo(f"volskin: error: {' '.join(message.split())}", err=True)
    sys.exit(code)


def main() -> None:
    """The ``volskin`` entry point: every outcome is one stderr line and a documented code."""
    report_native_crashes()
    try:
        _install_signal_handling()
        code = _main()
        _stop_if_signalled()
        sys.exit(code)
    except (click.Abort, KeyboardInterrupt, Interrupted):
        _fail(_signal_message(signal.SIGINT), EXIT_SIGINT)
    except Terminated:
        _fail(_signal_message(signal.SIGTERM), EXIT_SIGTERM)


def _main() -> int:
    try:
        code = cli.main(standalone_mode=False, prog_name="volskin")
    except click.exceptions.NoArgsIsHelpError as error:
        error.show()
        return EXIT_USAGE
    except click.UsageError as error:
        where = error.ctx.command_path if error.ctx is not None else "volskin"
        _fail(f"{error.format_message().rstrip('.')} (see '{where} --help')", EXIT_USAGE)
    except click.ClickException as error:
        _fail(error.format_message(), error.exit_code)
    return code if isinstance(code, int) else 0
