"""The ``fem-morph`` command line: run a scene, list the bundled scenes, show a finished run.

    fem-morph run SCENE [--out DIR] [--quiet | --verbose] [--set KEY=VALUE ...] [--stop-after K]
    fem-morph list
    fem-morph show RESULT_DIR

SCENE is a TOML file or the name of a bundled scene (``fem-morph list``). ``run`` works under
``mpirun -n N fem-morph run ...`` (progress and messages from rank 0 only). Exit status: 0 all
solves converged, 1 a bad scene/data file (message on stderr), 2 a solve did not converge
(outputs still written), 3 stopped by ``--stop-after`` (rerun to resume a family).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import fem_morph  # noqa: F401  (first: VTK's OpenGL before dolfinx; see fem_morph/__init__)


def _parser():
    p = argparse.ArgumentParser(prog="fem-morph", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene file (or a bundled scene by name)")
    r.add_argument("scene", help="scene .toml file, or a bundled scene name")
    r.add_argument("--out", default=None, help="output folder (default output/<scene name>)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--quiet", "-q", action="store_true", help="no progress, only errors")
    g.add_argument("--verbose", "-v", action="store_true", help="more detail")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, e.g. --set domain.n_triangles=1000 "
                   "--set 'family.values=[0, 0.5]' (TOML syntax)")
    r.add_argument("--stop-after", type=int, default=None, metavar="K",
                   help="stop after K family members computed in this run (resume by rerunning;"
                   " also FEM_MORPH_STOP_AFTER=K)")
    sub.add_parser("list", help="list the bundled scenes")
    s = sub.add_parser("show", help="summary of a finished run folder")
    s.add_argument("result", help="a run folder (with summary.json)")
    return p


def _err(msg):
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank == 0:
        print(f"fem-morph: error: {msg}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from . import scenes
    from .metric import MetricInputError
    from .userdata import UserDataError

    if args.command == "list":
        import tomllib

        for name, path in scenes.bundled().items():
            d = tomllib.loads(path.read_text())
            print(f"{name:28s} {d.get('description', '')}")
        print(f"\n(files in {Path(scenes.__file__).parent / 'scenes'}; run one with "
              "`fem-morph run NAME --out DIR`)")
        return 0
    if args.command == "show":
        try:
            print(scenes.show(args.result))
        except scenes.SceneError as e:
            print(f"fem-morph: error: {e}", file=sys.stderr)
            return 1
        return 0
    # run
    try:
        path = scenes.find(args.scene)
        scene = scenes.load(path, args.set)
    except scenes.SceneError as e:
        _err(e)
        return 1
    out = args.out or str(Path("output") / scene.name)
    level = 0 if args.quiet else (2 if args.verbose else 1)
    if level < 2:  # the JIT's build chatter (distutils lowers the root logger to INFO)
        import logging

        logging.getLogger().addFilter(lambda record: record.levelno >= logging.WARNING)
    try:
        summary = scenes.run(scene, out, verbosity=level, stop_after=args.stop_after,
                             scene_file=path)
    except scenes.StopRequested as e:
        _err(e)
        return 3
    except scenes.SolveFailed as e:
        _err(e)
        return 2
    except (scenes.SceneError, UserDataError, MetricInputError) as e:
        _err(e)
        return 1
    except ValueError as e:  # the library's input errors (TargetError, ShellInputError, ...)
        _err(f"{type(e).__name__}: {e}")
        return 1
    return 0 if summary.get("converged") in (True, None) else 2


if __name__ == "__main__":
    sys.exit(main())
