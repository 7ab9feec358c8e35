"""The run store: manifests and fingerprints, member folders written atomically, the conflict check
of a rerun, a single run moved into place, a family member's exact solver state."""
from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import fem_morph

from .. import compat
from ..io import _jsonable, gather_rows
from .schema import Scene, SceneError


def member_dir(param, value) -> str:
    """A member's folder name: the parameter and its exact value (``repr``: distinct values
    give distinct folders, e.g. ``tau=0.9`` and ``tau=0.90001``)."""
    return f"{param}={float(value)!r}"


class MemberWriter:
    """Write one member's files into ``members/.NAME.partial`` and rename to ``members/NAME``
    when complete (atomic: an interrupted run leaves no half-written member)."""

    def __init__(self, root, name, comm):
        self.final = Path(root) / "members" / name
        self.tmp = Path(root) / "members" / f".{name}.partial"
        self.comm = comm
        if comm.rank == 0:
            if self.tmp.exists():
                shutil.rmtree(self.tmp)
            self.tmp.mkdir(parents=True)
        comm.barrier()

    def commit(self):
        self.comm.barrier()
        if self.comm.rank == 0:
            if self.final.exists():
                shutil.rmtree(self.final)
            os.replace(self.tmp, self.final)
        self.comm.barrier()


def finished(root, name, fingerprint=None) -> bool:
    """A member folder with its ``summary.json`` (and, when ``fingerprint`` is given, made
    with those parameters)."""
    p = Path(root) / "members" / name / "summary.json"
    if not p.exists():
        return False
    if fingerprint is None:
        return True
    return read_json(p).get("fingerprint") == fingerprint


MANIFEST = "manifest.json"


_FILE_KEYS = (("target", "file"), ("director", "file"), ("activate", "lam_file"),
              ("inverse", "pin_outline"))


class RunConflict(SceneError):
    """The output folder holds results of another scene (or is not a run folder): the
    message names the differing keys; ``overwrite`` replaces them."""


class FolderBusy(RunConflict):
    """Another run is writing into the output folder (its lock file names it)."""


def read_json(path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def _canonical(x) -> str:

    return json.dumps(_jsonable(x), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def _sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def resolved(scene: Scene) -> dict:
    """What determines a run's results: the validated scene with every default filled in
    (without name and description), the content hash of every data file it reads, and the
    fem-morph version."""
    d = scene.as_dict()
    d.pop("name", None)
    d.pop("description", None)
    if not d["inverse"].get("shape"):  # (unset: the metric design; a scene without the keys
        d["inverse"].pop("shape", None)  # keeps the fingerprint it had before they existed)
        d["inverse"].pop("refine", None)
    inputs = {}
    for sec, key in _FILE_KEYS:
        name = getattr(getattr(scene, sec), key)
        if name:
            p = Path(name).expanduser()
            p = p if p.is_absolute() else Path(scene.base_dir) / p
            if p.is_file():
                inputs[f"{sec}.{key}"] = {"path": str(p.resolve()), "sha256": _sha256_file(p)}
    return {"scene": d, "inputs": inputs, "fem_morph": fem_morph.__version__}


def fingerprint(data) -> str:
    """SHA-256 of the canonical JSON of ``data`` (e.g. :func:`resolved`)."""
    return hashlib.sha256(_canonical(data).encode()).hexdigest()


def _flatten(d, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differences(old: dict, new: dict) -> list:
    """'key: old → new' for every differing leaf of two :func:`resolved` dicts (inputs by
    their content hash)."""
    def flat(r):
        f = _flatten(r.get("scene", {}))
        f.update({f"{k} (contents)": v.get("sha256") for k, v in r.get("inputs", {}).items()})
        f["fem_morph version"] = r.get("fem_morph")
        return f

    a, b = flat(old), flat(new)
    out = []
    for k in sorted(set(a) | set(b)):
        if _canonical(a.get(k)) != _canonical(b.get(k)):
            if k.endswith("(contents)"):
                out.append(f"{k}: changed")
            else:
                out.append(f"{k}: {a.get(k, '(unset)')!r} → {b.get(k, '(unset)')!r}")
    return out


def _family_base(res: dict) -> dict:
    """The resolved scene of a family without its list of members (a member's fingerprint
    depends on its own value and path, not on the other members)."""
    base = copy.deepcopy(res)
    base["scene"].get("family", {}).pop("values", None)
    return base


def member_fingerprint(res: dict, value, path=None) -> str:
    """A family member's fingerprint: the family's resolved scene without its values, the
    member's value and (continuation families) the values its path went through."""
    return fingerprint({"family": _family_base(res), "member": float(value),
                        "path": [float(v) for v in path] if path is not None else None})


def _blocked(out: Path) -> str | None:
    """The message for an ``--out`` that is a file or lies under one (None if it is not)."""
    blocked = next((q for q in [out, *out.parents] if q.exists() and not q.is_dir()), None)
    if blocked is None:
        return None
    return (f"--out {out}: {blocked} is a file, not a folder" if blocked != out else
            f"--out {out} is a file, not a folder")


def _probe_writable(folder: Path):
    """Create and remove a file in ``folder``: an OSError if it cannot be written."""
    try:
        fd, name = tempfile.mkstemp(dir=folder, prefix=".fem-morph-probe.")
    except OSError as e:
        raise OSError(e.errno, e.strerror, str(folder)) from None
    os.close(fd)
    os.unlink(name)


def lock_path(out: Path) -> Path:
    """The lock file of run folder ``out``: beside it (a single run replaces the folder whole),
    ``.<name>.lock``."""
    return out.parent / f".{out.name}.lock"


def _pid_alive(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError, TypeError):
        return True
    return True


def _holder(info: dict) -> str:
    if not info:
        return "an unknown run (the lock file is unreadable)"
    started = info.get("started")
    return (f"pid {info.get('pid')} on host {info.get('host')}"
            + (f", started {started}" if started else "")
            + (f" ({' '.join(info['argv'])})" if info.get("argv") else ""))


class FolderLock:
    """One run at a time per run folder: rank 0 creates the lock file (:func:`lock_path`)
    exclusively (a complete file hard-linked into place, so the lock is never half-written),
    holding the host, pid, start time and command. A lock whose pid is dead on this host is
    stale: it is removed and reported (``stale``). Any other lock refuses the run
    (:class:`FolderBusy`, naming the holder). The folder's writability is checked here too,
    before anything is solved. Collective (the error is raised on every rank)."""

    def __init__(self, out: Path, comm):
        self.out, self.comm, self.path = Path(out), comm, lock_path(Path(out))
        self.held, self.stale = False, None

    def acquire(self):
        err, kind = None, None
        if self.comm.rank == 0:
            try:
                err = _blocked(self.out)
                if err is None:
                    self.out.parent.mkdir(parents=True, exist_ok=True)
                    err = self._take()
                    kind = "busy" if err else None
                    if err is None:
                        for d in (self.out, self.out / "members"):
                            if d.is_dir():
                                _probe_writable(d)
                else:
                    kind = "conflict"
            except OSError as e:
                where = e.filename or self.out
                err = (f"--out {self.out}: cannot write into {where} ({e.strerror or e}); "
                       "choose a folder you can write to")
                kind = "conflict"
                if self.held:
                    self.release()
        err, kind, self.stale = self.comm.bcast((err, kind, self.stale), root=0)
        if err:
            raise (FolderBusy if kind == "busy" else RunConflict)(err)
        self.held = True
        return self

    def _take(self) -> str | None:
        me = {"host": socket.gethostname(), "pid": os.getpid(),
              "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "argv": sys.argv,
              "ranks": self.comm.size}
        tmp = self.path.with_name(f"{self.path.name}.{me['host']}.{me['pid']}.tmp")
        tmp.write_text(json.dumps(me))
        try:
            for _ in range(3):
                try:
                    os.link(tmp, self.path)
                    self.held = True
                    return None
                except FileExistsError:
                    pass
                info = read_json(self.path)
                if not (info and info.get("host") == me["host"]
                        and not _pid_alive(info.get("pid"))):
                    if not self.path.exists():
                        continue  # released meanwhile: try again
                    return (f"{self.out} is in use: another run is writing into it ("
                            f"{_holder(info)}; lock file {self.path}); wait for it to end or "
                            "choose another --out (if that run is gone, remove the lock file)")
                # stale: its pid is dead on this host; move it aside, check it is the same
                aside = self.path.with_name(f"{self.path.name}.stale.{me['pid']}")
                try:
                    os.replace(self.path, aside)
                except FileNotFoundError:
                    continue
                if read_json(aside) == info:
                    aside.unlink()
                    self.stale = (f"a stale lock of {_holder(info)} (no such process) was "
                                  f"removed from {self.path}")
                else:  # another run took the lock meanwhile: give it back
                    try:
                        os.link(aside, self.path)
                    except FileExistsError:
                        pass
                    aside.unlink()
            return f"{self.out} is in use: could not take its lock {self.path}"
        finally:
            tmp.unlink(missing_ok=True)

    def release(self):
        if self.comm.rank == 0 and self.held:
            info = read_json(self.path)
            if info.get("pid") == os.getpid() and info.get("host") == socket.gethostname():
                self.path.unlink(missing_ok=True)
        self.held = False


def lock_holder(out: Path) -> dict | None:
    """The run holding ``out``'s lock (its host, pid, ...), None when there is none; a lock
    of a dead pid on this host gets ``stale = True``."""
    p = lock_path(Path(out).resolve())
    if not p.exists():
        return None
    info = read_json(p)
    if info.get("host") == socket.gethostname() and not _pid_alive(info.get("pid")):
        info["stale"] = True
    return info


_STORE_NAMES = {MANIFEST, "summary.json", "run.log", "previous", "members",
                "family_table.md"}


def _store_temp(name: str) -> bool:
    """A name the store gives its own temporary files (an interrupted atomic write, a
    member's partial folder)."""
    return name.startswith(".") and name.endswith((".tmp", ".partial"))


def foreign_entries(out: Path, manifest: dict | None) -> list:
    """What in run folder ``out`` no run into it wrote: top-level entries not in the
    manifest's ``written`` list (nor the store's own files, nor the summary's ``files``), and
    entries of ``members/`` that are not finished members (a member folder with its
    ``summary.json`` and fingerprint) or the store's temporary ones."""
    owned = set(_STORE_NAMES) | set((manifest or {}).get("written", []))
    owned |= {Path(f).parts[0] for f in read_json(out / "summary.json").get("files", []) if f}
    out_list = [p.name for p in sorted(out.iterdir())
                if p.name not in owned and not _store_temp(p.name)]
    members = out / "members"
    if members.is_dir():
        out_list += [f"members/{q.name}" for q in sorted(members.iterdir())
                     if not _store_temp(q.name) and not (
                         q.is_dir() and read_json(q / "summary.json").get("fingerprint"))]
    return out_list


def written_entries(folder: Path) -> list:
    """The top-level entries of a run folder at the end of a run (the manifest's
    ``written``: what a rerun may replace)."""
    return sorted(p.name for p in Path(folder).iterdir() if not _store_temp(p.name))


def check_output(out: Path, res: dict) -> str:
    """What a run into ``out`` would find, read only (``fem-morph check``): a file in the way,
    a folder that cannot be written (the nearest existing one is probed with a temporary
    file), a busy folder (its lock) are SceneErrors; otherwise one line says whether the run
    would start, resume or be refused (and why)."""
    out = Path(out).resolve()
    err = _blocked(out)
    if err:
        raise RunConflict(err)
    probe = next(q for q in [out, *out.parents] if q.exists())
    try:
        _probe_writable(probe)
        if (out / "members").is_dir():
            _probe_writable(out / "members")
    except OSError as e:
        raise RunConflict(f"--out {out}: cannot write into {e.filename or probe} "
                          f"({e.strerror or e}); choose a folder you can write to") from None
    holder = lock_holder(out)
    if holder and not holder.get("stale"):
        raise FolderBusy(f"{out} is in use: another run is writing into it ({_holder(holder)};"
                         f" lock file {lock_path(out)})")
    if not out.exists():
        return f"{out}: a new folder"
    try:
        old = check_folder(out, res, False, _Self())
    except RunConflict as e:
        return f"{out}: a run would be refused: {e}"
    return (f"{out}: empty" if old is None else
            f"{out}: holds this scene's results (a run resumes or repeats it)")


class _Self:
    """A one-rank stand-in for a communicator (the read-only checks of ``check``)."""
    rank, size = 0, 1

    def bcast(self, x, root=0):
        return x


def check_folder(out: Path, res: dict, overwrite: bool, comm) -> dict | None:
    """Refuse a folder that holds another scene's results (RunConflict naming the differing
    keys) unless ``overwrite``; refuse a non-empty folder that is not a run folder, and a
    file. Returns the folder's previous manifest (None if there is none)."""
    err, old = None, None
    if comm.rank == 0:
        old = read_json(out / MANIFEST) if (out / MANIFEST).exists() else None
        err = _blocked(out)
        foreign = foreign_entries(out, old) if err is None and out.is_dir() and (
            old is not None or (out / "summary.json").exists() or (out / "members").exists()) \
            else []
        if err:
            pass
        elif foreign:
            err = (f"{out} holds {', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}"
                   ", which no run into this folder wrote (another run's folder, or a file of "
                   "yours?); a rerun would remove them: move them elsewhere, or choose another "
                   "--out")
        elif out.exists() and old is None:
            left = [p.name for p in out.iterdir() if p.name != "run.log"]
            if left and ((out / "summary.json").exists() or (out / "members").exists()):
                if not overwrite:
                    err = (f"{out} holds results without a manifest (an older fem-morph); pass "
                           "--overwrite to replace them, or choose another --out")
            elif left:
                err = (f"{out} is not empty and is not a fem-morph run folder (it holds "
                       f"{', '.join(sorted(left)[:5])}{', ...' if len(left) > 5 else ''}); "
                       "choose an empty or new folder")
        elif old is not None and old.get("fingerprint") != fingerprint(res) and not overwrite:
            diff = differences(old.get("resolved", {}), res)
            shown = "; ".join(diff[:10]) + (f"; ... ({len(diff)} in all)" if len(diff) > 10
                                             else "")
            err = (f"{out} holds results of another scene ({shown or 'fingerprints differ'}); "
                   "pass --overwrite to replace them (family members made with the same "
                   "parameters are kept), or choose another --out")
    err = comm.bcast(err, root=0)
    if err:
        raise RunConflict(err)
    return comm.bcast(old, root=0)


def prepare_family_folder(ctx):
    """Once a family's members are registered, before it runs: remove leftovers of
    interrupted members (``.NAME.partial``); when ``--overwrite`` replaces another scene's
    results, remove every member not made with this run's parameters (logged)."""
    out, comm = ctx.out, ctx.comm
    if comm.rank == 0:
        members = out / "members"
        if members.exists():
            for p in members.iterdir():
                if _store_temp(p.name):
                    shutil.rmtree(p, ignore_errors=True)
                elif ctx.replacing and not finished(
                        out, p.name, ctx.members.get(p.name, {}).get("fingerprint", "-")):
                    shutil.rmtree(p)
                    ctx.progress.info(f"{p.name}: made with other parameters, removed "
                                      "(--overwrite)")
    comm.barrier()


def publish(work: Path, out: Path, status: str, comm) -> str | None:
    """Move a single run's temporary folder ``work`` into place at ``out`` (rank 0). A
    finished run replaces the previous folder whole (no stale file survives); a failed run
    keeps the last finished results in ``out/previous/``. Returns where previous results
    went (or None)."""
    note = None
    if comm.rank == 0:
        old = out.parent / f".{out.name}.old"
        if old.exists():
            shutil.rmtree(old)
        if out.exists():
            os.replace(out, old)
            if status != "finished":
                prev = old / "previous" if (old / "previous").is_dir() else (
                    old if read_json(old / "summary.json").get("status") == "finished"
                    else None)
                if prev is not None:
                    os.replace(prev, work / "previous")
                    note = "previous/"
        os.replace(work, out)
        if old.exists():
            shutil.rmtree(old)
    return comm.bcast(note, root=0)


def _global_node_ids(mesh):
    """The input (gmsh) index of every local geometry node: the same on any partition."""
    return np.asarray(mesh.geometry.input_global_indices, np.int64)


def save_state(path, prob, comm):
    """The solver's state exactly: u per geometry node and s = log λ per cell (the state
    vector's values, not λ: exp/log would not round-trip bit for bit), indexed by the mesh's
    input numbering (independent of the number of ranks)."""
    mesh = prob.mesh
    n_own_nodes = mesh.geometry.index_map().size_local
    n_own = compat.owned_cells(mesh)
    ids = gather_rows(comm, _global_node_ids(mesh)[:n_own_nodes])
    U = gather_rows(comm, prob.node_positions()[:n_own_nodes])
    O = gather_rows(comm, np.asarray(mesh.topology.original_cell_index[:n_own]))
    s_dofs = compat.cell_dofs(prob.W.sub(1))[:n_own, 0]
    S = gather_rows(comm, prob.w.x.array[s_dofs].copy())
    if comm.rank == 0:
        u = np.zeros((int(ids.max()) + 1, 2))
        u[ids] = U
        sg = np.zeros(int(O.max()) + 1)
        sg[O] = S
        np.savez(path, u=u, s=sg, lam=np.exp(sg))


def load_state(path, prob, comm):
    """Restore a state saved by :func:`save_state` exactly (every rank's owned and ghost
    values)."""
    mesh = prob.mesh
    data = None
    if comm.rank == 0:
        z = np.load(path)
        data = (z["u"], z["s"] if "s" in z.files else np.log(z["lam"]))
    u, sg = comm.bcast(data, root=0)
    xy = u[_global_node_ids(mesh)]
    prob.reset(flat_xy=xy, lam=1.0)
    n_loc = len(mesh.topology.original_cell_index)
    s_dofs = compat.cell_dofs(prob.W.sub(1))[:n_loc, 0]
    prob.w.x.array[s_dofs] = sg[np.asarray(mesh.topology.original_cell_index)]
    prob.w.x.scatter_forward()


def collect_members(root, names, members=None):
    """Every member's summary (``members``: folder → record; a member made with other
    parameters counts as not finished)."""
    out = []
    for nm in names:
        p = Path(root) / "members" / nm / "summary.json"
        d = read_json(p) if p.exists() else {}
        fp = (members or {}).get(nm, {}).get("fingerprint")
        if d and (fp is None or d.get("fingerprint") == fp):
            d.pop("minimiser", None)
            out.append(dict(d, dir=f"members/{nm}"))
        else:
            out.append({"dir": f"members/{nm}", "status": "not finished",
                        **(members or {}).get(nm, {})})
    return out
