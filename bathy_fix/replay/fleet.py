"""Batch replay: many bags (a fleet's mission archive), each replayed as one task of a
:class:`bathy_fix.batch.Scheduler` (in process, a Dask LocalCluster or a Dask scheduler).

``bathy_fix replay BAG [BAG ...] --out DIR`` (or a folder of bags) replays every bag exactly
as a single replay does (:func:`bathy_fix.replay.replay`) into ``DIR/<bag name>/`` (``bag/``,
``summary.json``, ``report.png``), and keeps a *fleet table* of the batch:
``DIR/fleet.csv`` and ``DIR/fleet.json`` (one row per bag, :data:`FLEET_COLUMNS`: the
outcome or the error, the pings by status, the fix, EKF and INS errors where the bag has
ground truth, the timings) and ``DIR/fleet.png`` (:func:`bathy_fix.plots.fleet.plot_fleet`).

How a batch goes, in :class:`Fleet`:

1. the bags are named (a folder's ``<name>``, a storage file's stem; two bags of one name by
   their parent folder too: ``a_demo``, ``b_demo``); an output folder that is or holds an
   input bag (or lies inside one) is refused;
2. each bag's *fingerprint* (:func:`fingerprint`: the bag's files with their sizes and
   modification times, the map file likewise, both nodes' parameters, the options, the
   package version) is compared with ``DIR/<name>/replay_inputs.json`` (:data:`INPUTS_NAME`),
   which a fleet task writes before it starts (``complete: false``) and again once the
   bag's outputs are written (``complete: true``).  A bag whose outputs are complete with
   the same fingerprint is skipped (its row is rebuilt from its ``summary.json``); one
   complete with another fingerprint, or any replay output that no fleet task made, would
   be overwritten: refused, all such bags named in one error, unless ``force``, which also
   replays the complete ones again.  An unfinished attempt (``complete: false``: an
   interrupted batch, a worker that died) is cleared and run again;
3. the tasks run on the scheduler (:meth:`bathy_fix.batch.Scheduler.run`): a bag that raises
   (not a bag, a missing topic, a map that does not load) becomes a ``failed`` row naming
   its error, and the batch goes on; a bag whose worker dies under it is run again on
   another worker by the Dask scheduler, and the new attempt clears what the dead one left;
4. the table is rewritten (atomically) as bags finish (at most once a second) and at the
   end, so that an interrupted batch keeps the rows of its finished bags; the figure is
   drawn at the end.  The table holds the bags of this batch (complete ones included), not
   every folder ``DIR`` may hold.

The bags, the map and ``DIR`` must be at the same paths for the workers (a LocalCluster's
are; a remote cluster's need a shared file system): the workers read the bags and the map
and write the outputs themselves.  On a cluster every bag is replayed in its worker's
process (``jobs`` 1): the parallelism is across bags.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.pipeline import OUTCOME_STATUSES
from ..errors import BagError, MapError
from .data import ReplayOptions
from .run import is_replay_output

__all__ = ["FLEET_COLUMNS", "FLEET_FILES", "INPUTS_NAME", "OUTPUTS", "BagJob", "Fleet",
           "FleetSettings", "bag_name", "find_bags", "folder_bags", "fingerprint", "fleet_row",
           "format_fleet", "is_bag_like", "load_map", "read_inputs", "replay_bag"]

#: A bag output's record of what it was replayed from (the fingerprint) and whether it is
#: complete.
INPUTS_NAME = "replay_inputs.json"

#: What a replay writes into its folder (a fleet task clears these before it runs again).
OUTPUTS = ("bag", "summary.json", "report.png")

#: The fleet's own files in DIR.
FLEET_FILES = ("fleet.csv", "fleet.json", "fleet.png")

_STORAGE_SUFFIXES = (".mcap", ".db3")

#: During a batch the table is rewritten after a bag when this many seconds have passed
#: since it last was (a 1,000-row table takes about 60 ms to write), and at the end.
_TABLE_EVERY_S = 1.0

#: The columns of ``fleet.csv`` (``fleet.json`` rows have the same keys); ``status_<s>``
#: for every status of :data:`bathy_fix.core.pipeline.OUTCOME_STATUSES`.  Errors in m
#: (medians and 90th percentiles over the ok fixes / the EKF outputs; ``final`` = at the
#: end of the bag), NEES means (3-D), times in s (``wall_s``: the bag's task, map load and
#: writing included; ``replay_s``: the replay itself), ``per_fix_ms_p50`` in ms.
FLEET_COLUMNS: tuple[str, ...] = (
    "name", "bag", "outcome", "skipped", "error", "pings_total", "pings_ok",
    *(f"status_{s}" for s in OUTCOME_STATUSES),
    "has_ground_truth", "fix_h_median_m", "fix_h_p90_m", "fix_v_median_m", "fix_nees_mean",
    "fix_crlb_sigma_h_median_m", "ekf_h_median_m", "ekf_h_p90_m", "ekf_h_final_m",
    "ekf_nees_mean", "ins_h_final_m", "bag_duration_s", "replay_s", "wall_s",
    "real_time_factor", "per_fix_ms_p50", "warnings", "worker")


# ----------------------------------------------------------------------------- the bags
def is_bag_like(path: str | os.PathLike) -> bool:
    """True when ``path`` is replayed as one bag: a file (a bare ``.mcap`` / ``.db3``; any
    other file fails as not a bag), a folder with a ``metadata.yaml``, or a folder whose
    storage files carry its name as rosbag2 writes them (``<name>.mcap``, ``<name>_0.mcap``
    ...: a recording killed before its metadata was written).  Any other folder is a folder
    of bags."""
    p = Path(path)
    if not p.is_dir():
        return True
    if (p / "metadata.yaml").exists():
        return True
    stems = [c.stem for c in p.iterdir() if c.is_file() and c.suffix in _STORAGE_SUFFIXES]
    return bool(stems) and all(s == p.name or (s.startswith(p.name + "_")
                                               and s[len(p.name) + 1:].isdigit())
                               for s in stems)


def folder_bags(folder: str | os.PathLike,
                exclude: Iterable[str | os.PathLike] = ()) -> list[Path]:
    """What a folder of bags holds: its storage files and its sub-folders (not hidden), by
    name; folders in ``exclude`` (the output folder) left out."""
    skip = {Path(e).resolve() for e in exclude}
    return [c for c in sorted(Path(folder).iterdir()) if not c.name.startswith(".")
            and (c.is_dir() or c.suffix in _STORAGE_SUFFIXES) and c.resolve() not in skip]


def find_bags(paths: Sequence[str | os.PathLike],
              exclude: Iterable[str | os.PathLike] = ()) -> list[Path]:
    """The bags of a batch, as absolute paths (symbolic links kept) in the order given.

    A path that :func:`is_bag_like`, or that does not exist, is one bag; so is a folder
    that holds nothing :func:`folder_bags` would take (its row will say why it is not a
    bag); any other folder is a folder of bags (each entry a bag, or a failed row).
    """
    out: list[Path] = []
    for raw in paths:
        p = Path(os.path.abspath(raw))
        kids = [] if not p.exists() or is_bag_like(p) else folder_bags(p, exclude)
        out.extend(kids or [p])
    return out


def bag_name(path: str | os.PathLike) -> str:
    """The output folder's name of a bag: a folder's name, a storage file's stem."""
    p = Path(path)
    return p.stem if p.suffix in _STORAGE_SUFFIXES else p.name


def _names_of(bags: Sequence[str | os.PathLike]) -> dict[str, Path]:
    """Output folder name -> bag (absolute), in the order given; a bag given twice counts
    once.  Bags of one name (``a/demo``, ``b/demo``) are told apart by their parent folder's
    name (``a_demo``, ``b_demo``), then by a number (``demo-2``)."""
    paths = list(dict.fromkeys(Path(os.path.abspath(b)) for b in bags))
    count: dict[str, int] = {}
    for p in paths:
        count[bag_name(p)] = count.get(bag_name(p), 0) + 1
    out: dict[str, Path] = {}
    for p in paths:
        name = bag_name(p)
        if count[name] > 1:
            name = f"{p.parent.name}_{name}"
        base, k = name, 1
        while name in out:
            k += 1
            name = f"{base}-{k}"
        out[name] = p
    return out


def _files_stamp(path: Path) -> list | None:
    """[name, size, mtime_ns] of the file, or of the files in the folder; None if absent."""
    try:
        files = [path] if path.is_file() else sorted(c for c in path.iterdir() if c.is_file())
        return [[c.name, c.stat().st_size, c.stat().st_mtime_ns] for c in files]
    except OSError:
        return None


# ----------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class FleetSettings:
    """How every bag of a batch is replayed (picklable: it goes to the workers).

    Attributes
    ----------
    params, ekf_params : FixNodeParams, EkfNodeParams (validated); ``params.map_path`` an
        absolute path unless ``map_file`` is given
    map_file : str or None, absolute path of a map used instead of ``params.map_path``
        (read with the file's own CRS, as ``--map`` does)
    ekf, truth_topic, write_report : as :class:`bathy_fix.replay.ReplayOptions`
    jobs : worker processes for a bag's pings when the bags run in this process (0 = auto);
        on a cluster always 1
    params_files, ekf_params_files : the files the parameters were read from (recorded in
        each bag's summary.json; their values are in ``params`` / ``ekf_params``)
    """

    params: Any
    ekf_params: Any
    map_file: str | None = None
    ekf: bool = True
    truth_topic: str = "/ground_truth/odom"
    write_report: bool = True
    jobs: int = 1
    params_files: tuple = ()
    ekf_params_files: tuple = ()

    @property
    def map_path(self) -> str:
        """The map file every bag is matched against."""
        return self.map_file if self.map_file is not None else str(self.params.map_path)


def fingerprint(bag: str | os.PathLike, settings: FleetSettings) -> dict[str, Any]:
    """What a bag's outputs depend on, as JSON values (module docstring, step 2)."""
    bag, m = Path(bag), Path(settings.map_path)
    fp = {"version": __version__, "bag": str(bag), "bag_files": _files_stamp(bag),
          "map": str(m), "map_file": (_files_stamp(m) or [None])[0],
          "params": settings.params.to_dict(), "ekf_params": settings.ekf_params.to_dict(),
          "options": {"map_override": settings.map_file is not None, "ekf": settings.ekf,
                      "truth_topic": settings.truth_topic,
                      "write_report": settings.write_report}}
    return json.loads(json.dumps(fp))  # tuples -> lists, as read back


def _differences(old: dict, new: dict) -> str:
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            names = [n for n in sorted(set(a) | set(b)) if a.get(n) != b.get(n)]
            out.append(f"{k} {', '.join(names)}")
        else:
            out.append(k)
    return "; ".join(out) or "unreadable record"


def _names(names: Sequence[str], most: int = 8) -> str:
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


# ----------------------------------------------------------------------------- the task
_MAPS: dict[tuple, Any] = {}


def load_map(settings: FleetSettings) -> Any:
    """The BathymetryMap of ``settings``, loaded once per process (the last one is kept)."""
    from ..core.bathymetry import BathymetryMap

    p = settings.params
    key = (settings.map_path, str((_files_stamp(Path(settings.map_path)) or [None])[0]),
           settings.map_file is None and (p.map_crs, p.map_depth_positive))
    if key not in _MAPS:
        if settings.map_file is not None:
            if not Path(settings.map_file).is_file():
                raise MapError(f"--map {settings.map_file} does not exist")
            m = BathymetryMap.from_file(settings.map_file)
        else:
            m = p.load_map()
        _MAPS.clear()
        _MAPS[key] = m
    return _MAPS[key]


def read_inputs(folder: str | os.PathLike) -> dict | None:
    """``folder/replay_inputs.json`` (``fingerprint``, ``complete``, ...) or None."""
    try:
        d = json.loads((Path(folder) / INPUTS_NAME).read_text())
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) and "fingerprint" in d else None


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _clear_outputs(folder: Path) -> None:
    for name in OUTPUTS:
        p = folder / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def replay_bag(bag: str, folder: str, settings: FleetSettings, fp: dict,
               force: bool = False) -> dict[str, Any]:
    """One bag of a batch (what a worker runs): replay ``bag`` into ``folder``.

    Clears what an earlier attempt of a fleet task (or, with ``force``, any replay) left in
    ``folder`` (:data:`OUTPUTS`; nothing else), records ``fp`` as incomplete, replays, then
    records it as complete.  Returns the bag's fleet row (:func:`fleet_row`).

    Raises
    ------
    BagError
        ``folder`` holds outputs no fleet task made (without ``force``); whatever
        :func:`bathy_fix.replay.replay` raises (the folder is removed again if the attempt
        left nothing in it but its record).
    """
    from . import replay

    t0 = time.perf_counter()
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    if read_inputs(out) is not None or force:
        _clear_outputs(out)
    elif any((out / n).exists() for n in OUTPUTS[1:]) or (
            (out / "bag").exists() and not is_replay_output(out / "bag")):
        raise BagError(f"{out} holds outputs that no fleet replay made: pass --force to "
                       "replace them")
    elif (out / "bag").exists():  # an earlier single replay's output bag (as a rerun does)
        shutil.rmtree(out / "bag")
    worker = f"{socket.gethostname()}:{os.getpid()}"
    _write_json(out / INPUTS_NAME, {"fingerprint": fp, "complete": False, "worker": worker})
    try:
        opts = ReplayOptions(params=settings.params, ekf_params=settings.ekf_params,
                             ekf=settings.ekf, truth_topic=settings.truth_topic,
                             bmap=load_map(settings), jobs=settings.jobs, progress=False,
                             write_report=settings.write_report,
                             params_files=settings.params_files,
                             ekf_params_files=settings.ekf_params_files)
        data = replay(bag, out, opts)
        if any(w.startswith("interrupted") for w in data.warnings):
            raise KeyboardInterrupt  # outputs of part of the bag: not complete, rerun it
    except BaseException:
        if [p.name for p in out.iterdir()] == [INPUTS_NAME]:
            shutil.rmtree(out, ignore_errors=True)
        raise
    wall = time.perf_counter() - t0
    _write_json(out / INPUTS_NAME, {"fingerprint": fp, "complete": True, "worker": worker,
                                    "wall_s": wall})
    summary = json.loads((out / "summary.json").read_text())  # the row says what it says
    return fleet_row(bag_name(bag), bag, summary, wall_s=wall, worker=worker)


# ----------------------------------------------------------------------------- rows
def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def fleet_row(name: str, bag: str | os.PathLike, summary: dict | None, *,
              outcome: str | None = None, error: str = "", skipped: bool = False,
              wall_s: float | None = None, worker: str = "") -> dict[str, Any]:
    """A bag's row of the fleet table (:data:`FLEET_COLUMNS`) from its ``summary.json``
    content (None for a bag that failed: ``outcome`` 'failed' and its ``error``).

    ``outcome`` defaults to 'ok', or 'off_map' when every ping's INS position was off the
    map (the replay's own exit code 2 case)."""
    s = summary or {}
    p = s.get("pings") or {}
    by = p.get("by_status") or {}
    if outcome is None:
        off = _get(s, "map_coverage", "pings_off_map") or 0
        outcome = "off_map" if p.get("total") and off == p.get("total") else "ok"
        if outcome == "off_map" and not error:
            error = "the map does not cover the track (every ping's INS position is off it)"
    row: dict[str, Any] = {
        "name": name, "bag": str(bag), "outcome": outcome, "skipped": bool(skipped),
        "error": error, "pings_total": p.get("total"), "pings_ok": p.get("ok")}
    for st in OUTCOME_STATUSES:
        row[f"status_{st}"] = int(by.get(st, 0)) if summary is not None else None
    row.update({
        "has_ground_truth": s.get("has_ground_truth"),
        "fix_h_median_m": _get(s, "fixes", "horizontal_error_m", "median"),
        "fix_h_p90_m": _get(s, "fixes", "horizontal_error_m", "p90"),
        "fix_v_median_m": _get(s, "fixes", "vertical_error_m", "median"),
        "fix_nees_mean": _get(s, "fixes", "nees", "mean"),
        "fix_crlb_sigma_h_median_m": _get(s, "fixes", "crlb_sigma_h_m", "median"),
        "ekf_h_median_m": _get(s, "ekf", "horizontal_error_m", "median"),
        "ekf_h_p90_m": _get(s, "ekf", "horizontal_error_m", "p90"),
        "ekf_h_final_m": _get(s, "ekf", "horizontal_error_m", "final"),
        "ekf_nees_mean": _get(s, "ekf", "nees", "mean"),
        "ins_h_final_m": _get(s, "ins", "horizontal_error_m", "final"),
        "bag_duration_s": s.get("bag_duration_s"),
        "replay_s": _get(s, "timing", "wall_s", "total"),
        "wall_s": wall_s,
        "real_time_factor": _get(s, "timing", "real_time_factor"),
        "per_fix_ms_p50": _get(s, "timing", "per_fix_ms", "p50"),
        "warnings": len(s.get("warnings") or []) if summary is not None else None,
        "worker": worker})
    return row


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def format_fleet(rows: Sequence[dict]) -> str:
    """A short table of the fleet rows for the terminal: one line a bag."""
    head = ("bag", "outcome", "pings ok", "fix h median", "EKF h median", "wall s")
    lines = [head]
    for r in rows:
        ok = f"{r['pings_ok']}/{r['pings_total']}" if r["pings_total"] is not None else "-"
        what = r["outcome"] + (" (done earlier)" if r["skipped"] else "")
        lines.append((r["name"], what, ok,
                      *("-" if r[k] is None else f"{r[k]:.2f} m"
                        for k in ("fix_h_median_m", "ekf_h_median_m")),
                      "-" if r["wall_s"] is None else f"{r['wall_s']:.1f}"))
    widths = [max(len(str(ln[i])) for ln in lines) for i in range(len(head))]
    text = ["  ".join(str(c).ljust(w) for c, w in zip(ln, widths)).rstrip() for ln in lines]
    text += [f"{r['name']}: {r['error']}" for r in rows if r["error"]]
    return "\n".join(text)


# ----------------------------------------------------------------------------- the batch
@dataclass
class BagJob:
    """One bag of a batch: its name, input, output folder, fingerprint, and whether its
    outputs are complete already (skipped)."""

    name: str
    bag: Path
    folder: Path
    fingerprint: dict
    complete: bool = False


@dataclass
class Fleet:
    """A batch of bags replayed into ``out`` (module docstring).

    Build it with :meth:`plan`; :meth:`run` replays the bags on a scheduler, keeping
    :attr:`rows` (name -> fleet row) and rewriting the table as bags finish.
    """

    out: Path
    settings: FleetSettings
    jobs: list[BagJob]
    force: bool = False
    rows: dict[str, dict] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ planning
    @classmethod
    def plan(cls, bags: Sequence[str | os.PathLike], out: str | os.PathLike,
             settings: FleetSettings, *, force: bool = False) -> Fleet:
        """Name the bags, check their outputs (module docstring, steps 1-2).

        Raises
        ------
        BagError
            No bag; an output folder that is, holds or lies inside an input bag; outputs that
            would be overwritten (all named), without ``force``.
        """
        out = Path(out).resolve()
        if not bags:
            raise BagError("no bag to replay")
        jobs = [BagJob(n, b, out / n, fingerprint(b, settings))
                for n, b in _names_of(bags).items()]
        cls._no_overlap(jobs)
        refused: dict[str, list[str]] = {}
        for j in jobs:
            if why := cls._check(j, force):
                refused.setdefault(why, []).append(j.name)
        if refused:
            raise BagError(f"outputs in {out} would be overwritten (pass --force to replay "
                           "these bags again): " + "; ".join(
                               f"{_names(ns)}: {why}" for why, ns in refused.items()))
        return cls(out, settings, jobs, force)

    @staticmethod
    def _no_overlap(jobs: Sequence[BagJob]) -> None:
        """Refuse an output folder that is an input bag, lies inside one or holds one."""
        inputs = {j.bag.resolve(): j.bag for j in jobs}
        folders = {j.folder.resolve(): j.folder for j in jobs}
        for f, shown in folders.items():
            for p in (f, *f.parents):
                if p in inputs:
                    raise BagError(f"the output folder {shown} and the input bag "
                                   f"{inputs[p]} overlap: choose another --out")
        for b, shown in inputs.items():
            for p in b.parents:
                if p in folders:
                    raise BagError(f"the output folder {folders[p]} and the input bag "
                                   f"{shown} overlap: choose another --out")

    @staticmethod
    def _check(job: BagJob, force: bool) -> str:
        """'' when the bag may run (or is complete: ``job.complete`` set), else why not."""
        f = job.folder
        rec = read_inputs(f)
        if rec is not None and rec.get("complete") and (f / "summary.json").exists():
            if rec["fingerprint"] == job.fingerprint:
                job.complete = not force
                return ""
            return "" if force else (f"replayed with other inputs "
                                     f"({_differences(rec['fingerprint'], job.fingerprint)})")
        if rec is not None or force:
            return ""  # an unfinished attempt of a fleet task: cleared and run again
        if any((f / n).exists() for n in OUTPUTS[1:]):
            return "its folder holds a replay's outputs that no fleet replay made"
        if (f / "bag").exists() and not is_replay_output(f / "bag"):
            return "its folder's bag/ exists and is not a replay output"
        return ""

    # ------------------------------------------------------------------ running
    def run(self, scheduler: Any, progress: Callable[[int], Any] | None = None) -> Any:
        """Replay the bags not complete yet on ``scheduler`` (entered); returns its
        :class:`bathy_fix.batch.BatchReport`.  Rows: :attr:`rows`; the table is written
        as bags finish (at most once a second) and at the end (also when interrupted)."""
        from ..batch import Task

        settings = self.settings
        if scheduler.client is not None:  # a bag per worker process: no pool inside it
            settings = replace(settings, jobs=1)
        self.meta = {"where": scheduler.where, "started": time.time()}
        for j in self.jobs:
            self.rows[j.name] = (self._done_row(j) if j.complete else
                                 fleet_row(j.name, j.bag, None, outcome="pending"))
        tasks = [Task(j.name, replay_bag, (str(j.bag), str(j.folder), settings,
                                           j.fingerprint, self.force)) for j in self.jobs]
        complete = {j.name for j in self.jobs if j.complete}

        last = [0.0]

        def keep(task: Any, row: dict) -> None:
            self.rows[task.key] = row
            if time.monotonic() - last[0] >= _TABLE_EVERY_S:  # big fleets: not every bag
                self.write_table()
                last[0] = time.monotonic()

        report = None
        t0 = time.perf_counter()
        try:
            report = scheduler.run(tasks, keep, skip=lambda t: t.key in complete,
                                   progress=progress)
        finally:
            self.meta["elapsed_s"] = time.perf_counter() - t0
            if report is not None:
                for f in report.failed:
                    job = next(j for j in self.jobs if j.name == f.key)
                    self.rows[f.key] = fleet_row(job.name, job.bag, None, outcome="failed",
                                                 error=f"{f.error}: {f.message}")
            for name, row in self.rows.items():
                if row["outcome"] == "pending":
                    row["outcome"], row["error"] = "failed", "interrupted: not replayed"
            self.write_table()
        return report

    @staticmethod
    def _done_row(job: BagJob) -> dict:
        """The row of a bag complete from an earlier run, from its outputs."""
        rec = read_inputs(job.folder) or {}
        try:
            s = json.loads((job.folder / "summary.json").read_text())
        except (OSError, ValueError) as exc:
            return fleet_row(job.name, job.bag, None, outcome="failed", skipped=True,
                             error=f"summary.json unreadable: {exc}")
        return fleet_row(job.name, job.bag, s, skipped=True, wall_s=rec.get("wall_s"),
                         worker=rec.get("worker", ""))

    # ------------------------------------------------------------------ the table
    def table(self) -> list[dict]:
        """The rows in the order of the bags."""
        return [self.rows[j.name] for j in self.jobs if j.name in self.rows]

    def write_table(self) -> list[Path]:
        """``fleet.csv`` and ``fleet.json`` (atomically); returns their paths."""
        rows = self.table()
        self.out.mkdir(parents=True, exist_ok=True)
        cols = list(FLEET_COLUMNS)
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
        csv_path, json_path = self.out / "fleet.csv", self.out / "fleet.json"
        tmp = csv_path.with_name(f".fleet.csv.{os.getpid()}.tmp")
        tmp.write_text(buf.getvalue())
        os.replace(tmp, csv_path)
        counts: dict[str, int] = {}
        for r in rows:
            counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
        pings = {k: sum(r[k] or 0 for r in rows) for k in ("pings_total", "pings_ok")}
        _write_json(json_path, {
            "version": __version__, "out": str(self.out), "where": self.meta.get("where"),
            "elapsed_s": self.meta.get("elapsed_s"), "bags": len(rows), "outcomes": counts,
            "skipped": sum(bool(r["skipped"]) for r in rows), **pings,
            "map": self.settings.map_path, "columns": cols, "rows": rows})
        return [csv_path, json_path]

    def write_figure(self) -> Path:
        """``fleet.png`` (:func:`bathy_fix.plots.fleet.plot_fleet`)."""
        from ..plots.fleet import plot_fleet

        rows = self.table()
        n_ok = sum(r["outcome"] == "ok" for r in rows)
        title = (f"{len(rows)} bag{'s' * (len(rows) != 1)}: {n_ok} ok, "
                 f"{len(rows) - n_ok} not; replayed {self.meta.get('where', '')}")
        return plot_fleet(rows, self.out / "fleet.png", title=title)
