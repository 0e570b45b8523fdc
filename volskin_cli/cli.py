"""The ``volskin`` command line: parse, call the library, print, exit. Nothing else lives here."""

from __future__ import annotations

import logging
import os
import signal
import sys
from pathlib import Path

import click

from . import __version__
from .bake import METHODS, BakeOptions, bake
from .errors import VolskinError
from .frames import FrameSpecError, parse_frames

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_SOFTWARE = 70
EXIT_IOERR = 74
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

EXIT_CODES_HELP = """\b
Exit codes:
  0    success
  2    usage error (bad option or frame spec)
  64   bad config or preset
  65   bad input data (malformed skin, bad weights, joint index out of range,
       nothing to bake, rig does not match)
  66   input file missing or unreadable
  69   input needs an unsupported feature (e.g. a required glTF extension)
  70   internal error (a bug: please report it)
  73   cannot create the output (missing folder, permission, OUT equals IN)
  74   I/O error while writing
  130  interrupted (SIGINT); 143 terminated (SIGTERM)
"""

log = logging.getLogger("volskin")


class Progress:
    """A bar on stderr when it is a terminal, else ``ALF_PROGRESS nn%`` lines on stdout."""

    def __init__(self, mode: str):
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "lines"
        self.mode = mode
        self.last = -1

    def __call__(self, done: int, total: int) -> None:
        percent = 100 * done // max(total, 1)
        if self.mode == "bar":
            width = 30
            filled = width * done // max(total, 1)
            sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {percent:3d}% "
                             f"{done}/{total} frames")
            if done == total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        elif self.mode == "lines" and percent != self.last:
            sys.stdout.write(f"ALF_PROGRESS {percent}%\n")
            sys.stdout.flush()
        self.last = percent


def _raise_on_sigterm(signum, frame):  # noqa: ARG001 - signal handler signature
    raise SystemExit(EXIT_SIGTERM)


def _frames(ctx, param, value):
    if value is None:
        return None
    try:
        return parse_frames(value)
    except FrameSpecError as error:
        raise click.BadParameter(str(error)) from None


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, prog_name="volskin")
def cli() -> None:
    """volskin: constant-volume skinning for USD and glTF characters.

    Skins every frame of a character with the native UsdSkel kernel, corrects each frame so
    every body region keeps its rest volume, and writes per-frame point caches.
    """


@cli.command(epilog=EXIT_CODES_HELP)
@click.argument("source", type=click.Path(path_type=Path, dir_okay=False))
@click.argument("target", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--method", type=click.Choice(METHODS), default="none", show_default=True,
              help="Volume correction: 'none' is plain skinning, identical to "
                   "UsdSkel.BakeSkinning.")
@click.option("--frames", callback=_frames, metavar="SPEC",
              help="Frames to bake: 1001-1100, 1-100x2, 1-10y3, 1,5,9 and comma-joined "
                   "combinations. Default: the times UsdSkel.BakeSkinning would bake (every "
                   "time sample that drives the skinning, plus the stage's frames between them).")
@click.option("--animation", metavar="NAME|INDEX",
              help="glTF: the animation to bake, by name or index (default: the first).")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=24.0,
              show_default=True, help="glTF: frames per second to sample the animation at.")
@click.option("--weights", type=click.Choice(["normalize", "keep"]), default="normalize",
              show_default=True,
              help="glTF: renormalise skin weights that do not sum to 1 (with a warning), or "
                   "keep them as stored.")
@click.option("--progress", "progress_mode", type=click.Choice(["auto", "bar", "lines", "none"]),
              default="auto", show_default=True,
              help="auto: a bar on stderr in a terminal, otherwise 'ALF_PROGRESS nn%' lines on "
                   "stdout for render farms.")
@click.option("--report", "report_path", type=click.Path(path_type=Path, dir_okay=False),
              metavar="FILE.json", help="Write a machine-readable JSON report ('-' for stdout).")
@click.option("-q", "--quiet", is_flag=True, help="No progress and no summary; errors only.")
@click.option("--debug", is_flag=True, help="Show tracebacks for internal errors.")
def bake_command(source: Path, target: Path, method: str, frames, animation: str | None,
                 fps: float, weights: str, progress_mode: str, report_path: Path | None,
                 quiet: bool, debug: bool) -> None:
    """Bake SOURCE (USD or glTF) into a point cache TARGET (.usda, .usdc, .usd, .glb, .gltf).

    The output is written to a temporary file beside TARGET and renamed into place only when
    the whole bake succeeded; SOURCE is never modified.
    """
    if animation is not None and animation.isdigit():
        animation = int(animation)
    options = BakeOptions(method=method, frames=frames, animation=animation, fps=fps,
                          weights=weights)
    progress = None if quiet or progress_mode == "none" or report_path == Path("-") \
        else Progress(progress_mode)
    report = _run(lambda: bake(source, target, options, progress=progress), debug)
    if report_path is not None:
        text = report.to_json()
        if report_path == Path("-"):
            sys.stdout.write(text)
        else:
            _run(lambda: _write_report(report_path, text), debug)
    if not quiet:
        for warning in report.warnings:
            click.echo(f"volskin: warning: {warning}", err=True)
        click.echo(report.summary_line(), err=True)


cli.add_command(bake_command, name="bake")


def _write_report(path: Path, text: str) -> None:
    from ._atomic import atomic_outputs

    with atomic_outputs([path]) as (temporary,):
        temporary.write_text(text)


def _run(work, debug: bool):
    """Run library work, turning every failure into one stderr line and an exit code."""
    try:
        return work()
    except VolskinError as error:
        _fail(str(error), error.exit_code)
    except KeyboardInterrupt:
        _fail("interrupted", EXIT_SIGINT)
    except OSError as error:
        if debug:
            raise
        _fail(f"{error.filename or ''}: {error.strerror or error}".lstrip(": "), EXIT_IOERR)
    except Exception as error:  # noqa: BLE001 - the last line of defence for farm logs
        if debug:
            raise
        _fail(f"internal error: {type(error).__name__}: {error} (rerun with --debug)",
              EXIT_SOFTWARE)


def _fail(message: str, code: int):
    click.echo(f"volskin: error: {' '.join(message.split())}", err=True)
    sys.exit(code)


def main() -> None:
    signal.signal(signal.SIGTERM, _raise_on_sigterm)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    try:
        cli(standalone_mode=True)
    except KeyboardInterrupt:
        _fail("interrupted", EXIT_SIGINT)
