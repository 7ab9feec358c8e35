"""The ``fem-morph`` command line: run or check a scene, list the bundled scenes, show a run.

    fem-morph run SCENE [--out DIR] [--quiet | --verbose] [--set KEY=VALUE ...]
                        [--stop-after K] [--overwrite]
    fem-morph check SCENE [--set KEY=VALUE ...] [--out DIR]
    fem-morph list
    fem-morph show RESULT_DIR
    fem-morph --version

SCENE is a TOML file or the name of a bundled scene (``fem-morph list``). ``run`` works under
``mpirun -n N fem-morph run ...`` (progress and messages from rank 0 only; an error on any
rank ends every rank with the same exit status).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import fem_morph  # noqa: F401  (first: VTK's OpenGL before dolfinx; see fem_morph/__init__)

EXIT_OK = 0            # finished; every solve converged and every inverse result is a solution
EXIT_INPUT = 1         # bad scene, data file, command line or output folder; nothing was solved
#                        (or the run stopped on it: summary.json says status = failed)
EXIT_NOT_CONVERGED = 2  # a solve did not converge (outputs written), or a solve the rest of
#                        the scene starts from failed (status = failed)
EXIT_STOPPED = 3       # stopped by --stop-after / FEM_MORPH_STOP_AFTER (rerun to resume)
EXIT_NOT_SOLVED = 4    # finished and converged, but an inverse minimum is not a solution
#                        (W_s ≥ 0.01 in more than 1 % of the cells), or a shape design's
#                        activation from flat misses its target: summary.json → steps
EXIT_INTERNAL = 5      # an unexpected error (a bug): the traceback is in run.log

EPILOG = """exit status:
  0  finished: every solve converged and every inverse result is a solution
  1  bad scene, data file, command line or output folder (e.g. a folder holding another
     scene's results without --overwrite, a folder another run is writing into, a folder
     holding files no run into it wrote); message on stderr, no traceback; whatever
     needs no solve is checked before anything is solved or written
  2  a solve did not converge (outputs still written), or a solve the rest of the scene
     starts from failed (summary.json: status = failed)
  3  stopped by --stop-after K / FEM_MORPH_STOP_AFTER (rerun the same command to resume)
  4  finished, but an inverse minimum is not a solution (W_s >= 0.01 in more than 1 % of the
     cells), or a shape design ([inverse] shape) activated from flat is not on its target
     (RMS > 0.2 % of its size, its mirror image, or unstable): the run's summary.json names it
     under warnings and steps
  5  an unexpected internal error; the traceback is in the folder's run.log
"""


class _Parser(argparse.ArgumentParser):
    """Command-line errors exit with status 1 (argparse's own is 2, which means "a solve did
    not converge" here)."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message}\n")


def _parser():
    p = _Parser(prog="fem-morph", description=__doc__.split("\n\n")[0],
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"fem-morph {fem_morph.__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene file (or a bundled scene by name)", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("scene", help="scene .toml file, or a bundled scene name")
    r.add_argument("--out", default=None, help="output folder (default output/<scene name>)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--quiet", "-q", action="store_true", help="no progress, only errors and the "
                   "final verdict when it is not a clean finish")
    g.add_argument("--verbose", "-v", action="store_true", help="more detail")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set domain.n_triangles=1000 "
                   "--set 'family.values=[0, 0.5]' (TOML syntax)")
    r.add_argument("--stop-after", type=int, default=None, metavar="K",
                   help="stop after K family members computed in this run (resume by rerunning;"
                   " also FEM_MORPH_STOP_AFTER=K)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the results of another scene in --out (family members made "
                   "with the same parameters are kept)")
    c = sub.add_parser("check", help="validate a scene: print the resolved scene and the chain "
                       "it would run (exit 1 on errors)")
    c.add_argument("scene", help="scene .toml file, or a bundled scene name")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    c.add_argument("--out", default=None, help="the output folder a run would write (default "
                   "output/<scene name>): checked for writability, a lock, another scene")
    sub.add_parser("list", help="list the bundled scenes")
    s = sub.add_parser("show", help="summary of a run folder (finished, stopped, failed or "
                       "interrupted)")
    s.add_argument("result", help="a run folder")
    return p


def _rank():
    # (the imports of this module's functions are here, not at the top, so that `--help` and
    # `--version` do not load dolfinx and PETSc: this module imports in 0.4 s, with
    # fem_morph.scenes in 2.4 s)
    from mpi4py import MPI

    return MPI.COMM_WORLD.rank


def _err(msg):
    if _rank() == 0:
        print(f"fem-morph: error: {msg}", file=sys.stderr, flush=True)


def _say(msg):
    if _rank() == 0:
        print(f"fem-morph: {msg}", file=sys.stderr, flush=True)


def exit_status(summary: dict) -> int:
    """The exit status of a finished run from its summary (see EPILOG)."""
    if summary.get("converged") is False:
        return EXIT_NOT_CONVERGED
    if summary.get("solved") is False:
        return EXIT_NOT_SOLVED
    return EXIT_OK


def _not_clean(summary) -> str:
    """The steps that are not converged / not solutions, in one line."""
    bad = []
    for key, v in (summary.get("steps") or {}).items():
        if isinstance(v, str) and v not in ("solved", "converged"):
            bad.append(f"{key}: {v}")
        elif isinstance(v, dict) and v.get("ok") != v.get("of"):
            bad += [f"{key} {m}" for m in v.get("members", [])
                    if m.split(": ", 1)[-1] not in ("solved", "converged")][:3]
    return "; ".join(bad)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from . import scenes  # (here: see _rank)
    from .userdata import UserDataError

    if args.command == "list":
        import tomllib

        for name, path in scenes.bundled().items():
            d = tomllib.loads(path.read_text())
            print(f"{name:28s} {d.get('description', '')}")
        print(f"\n(files in {Path(scenes.__file__).parent / 'bundled'}; run one with "
              "`fem-morph run NAME --out DIR`)")
        return EXIT_OK
    if args.command == "show":
        try:
            print(scenes.show(args.result))
        except scenes.SceneError as e:
            print(f"fem-morph: error: {e}", file=sys.stderr)
            return EXIT_INPUT
        return EXIT_OK
    try:
        path = scenes.find(args.scene)
        scene = scenes.load(path, args.set)
    except scenes.SceneError as e:
        _err(e)
        return EXIT_INPUT
    if args.command == "check":
        try:
            text = scenes.describe(scene, path, args.out or str(Path("output") / scene.name))
        except (scenes.SceneError, UserDataError) as e:
            _err(e)
            return EXIT_INPUT
        print(text)
        return EXIT_OK
    out = args.out or str(Path("output") / scene.name)
    level = 0 if args.quiet else (2 if args.verbose else 1)
    if level < 2:  # the JIT's build chatter (distutils lowers the root logger to INFO)
        import logging

        logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)
    from mpi4py import MPI

    from .scenes.collective import SUCCESS_TIMEOUT, agree_status, all_arrive, channel, end_alone

    comm = MPI.COMM_WORLD
    channel(comm)  # (made while every rank is here)
    status, msg = _run(scenes, args, scene, path, out, level)
    if comm.size > 1:  # every rank ends with the same status, rank 0 says why
        if not all_arrive(comm, None if status else SUCCESS_TIMEOUT):
            end_alone(comm, status or EXIT_INTERNAL, msg or "a rank did not finish")
        status, msg = agree_status(comm, status, msg)
    if msg and not (args.quiet and status == EXIT_STOPPED):
        _say(msg)
    return status


def _run(scenes, args, scene, path, out, level) -> tuple:
    """Run the scene: (exit status, the line to print or None). An error raised on this rank
    alone (the others did not reach it) ends the job here (:func:`collective.end_alone`)."""
    try:
        summary = scenes.run(scene, out, verbosity=level, stop_after=args.stop_after,
                             scene_file=path, overwrite=args.overwrite)
    except Exception as e:
        status, msg = _failure(scenes, e, out)
        if getattr(e, "failed_alone", False):
            from mpi4py import MPI

            from .scenes.collective import end_alone

            end_alone(MPI.COMM_WORLD, status, msg.removeprefix("error: "))
        return status, msg
    status = exit_status(summary)
    if status == EXIT_NOT_CONVERGED:
        return status, f"finished, but a solve did not converge: {_not_clean(summary)} (exit 2)"
    if status == EXIT_NOT_SOLVED:
        inv = (summary.get("steps") or {}).get("inverse")
        what = ("a shape design's activation from flat misses its target" if inv in (
            None, "solved") or isinstance(inv, dict) and inv.get("ok") == inv.get("of")
            else "an inverse result is not a solution")
        return status, f"finished, but {what}: {_not_clean(summary)} (exit 4)"
    return status, None


def _failure(scenes, e, out) -> tuple:
    """(exit status, message) of an exception that ended a run."""
    from .metric import MetricInputError
    from .userdata import UserDataError

    if isinstance(e, scenes.StopRequested):
        return EXIT_STOPPED, f"error: {e}"
    if isinstance(e, scenes.SolveFailed):
        return EXIT_NOT_CONVERGED, f"error: {e}"
    if isinstance(e, (scenes.SceneError, UserDataError, MetricInputError)):
        return EXIT_INPUT, f"error: {e}"
    # a bug: the run recorded it (summary.json, run.log)
    return EXIT_INTERNAL, (f"error: internal error ({type(e).__name__}: {e}); the traceback "
                           f"is in {Path(out) / 'run.log'}")

if __name__ == "__main__":
    sys.exit(main())
