"""Scenes (kept for existing imports): everything of the :mod:`fem_morph.scene` package —
schema, build, store, report, forward, chains — under one name, private helpers included, so that
``from fem_morph import scenes; scenes.load(...); scenes.run(...)`` keeps working. New code
imports :mod:`fem_morph.scene`."""
from .scene import (
    build as _build,
    chains as _chains,
    forward as _forward,
    report as _report,
    schema as _schema,
    store as _store,
)

for _module in (_schema, _build, _store, _report, _forward, _chains):
    globals().update({k: v for k, v in vars(_module).items()
                      if not (k.startswith("__") or k == "annotations")})
del _module
