"""A sweep's tables on disk: streamed while it runs, so that a killed sweep can resume.

While a sweep runs, `DIR/in_progress/` receives each stretch's rows as they arrive: one
Parquet part per stretch (written whole, then renamed into place, so that a part is never
half there) and the same rows appended to `results.csv`. When the sweep ends, `DIR` gets
`results.parquet` and `results.csv` in grid order, `points.yaml` and `sweep.yaml` (what the
sweep was), and `in_progress/` goes. `--resume DIR` reads the rows already there (from the
finished tables or from the parts) and skips those points.
"""

from __future__ import annotations

import csv
import hashlib
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import yaml

from models.errors import InputError

RESULTS = {"status": pa.string(), "message": pa.string(), "T_min_s": pa.float64(),
           "T_lower_s": pa.float64(), "T_opt_s": pa.float64(), "gain": pa.float64(),
           "worst_case": pa.string(),
           "H_m": pa.float64(), "vertical_reaction_N": pa.float64(),
           "allowable_lateral_N": pa.float64(), "ipopt_status": pa.string(),
           "iterations": pa.int64(), "solve_s": pa.float64(), "nlp_built": pa.bool_(),
           "warm_started": pa.bool_(), "certified_by": pa.string(),
           "max_violation_m": pa.float64(), "fallback": pa.bool_()}
CONTACT = {"contact_verdict": pa.string(), "contact_peak_ratio": pa.float64(),
           "contact_worst_case": pa.string()}
ROBUST = {"recommended_cycle_s": pa.float64(), "recommended_over": pa.string(),
          "recommended_worst_ratio": pa.float64(), "recommended_by_exchange": pa.bool_()}
TIMING = {"elapsed_s": pa.float64()}
# a point whose worker was lost, or that ran out of time (resumed with a longer
# --point-timeout, say), is solved again on resume; any other row is its answer
REDO = {"lost", "timeout"}
PROGRESS = "in_progress"


def value_type(values: list) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    return pa.string()


def sweep_schema(params: dict[str, list], contact: bool, robust: bool = False) -> pa.Schema:
    """The parameters' columns (typed by their values), then the results'."""
    fields = [pa.field(name, value_type(values)) for name, values in params.items()]
    fields += [pa.field(n, t) for n, t in {**RESULTS,
                                           **(CONTACT if contact or robust else {}),
                                           **(ROBUST if robust else {}), **TIMING}.items()]
    return pa.schema(fields)


def point_key(row: dict, names: list[str]) -> tuple:
    """A point's identity: its parameters' values (numbers compared as floats)."""
    return tuple(float(row[n]) if isinstance(row[n], (int, float)) and not isinstance(
        row[n], bool) else row[n] for n in names)


def _typed(rows: list[dict], schema: pa.Schema) -> pa.Table:
    columns = {}
    for field in schema:
        values = [r.get(field.name) for r in rows]
        if pa.types.is_string(field.type):
            values = [None if v is None else str(v) for v in values]
        elif pa.types.is_floating(field.type):
            values = [None if v is None else float(v) for v in values]
        columns[field.name] = pa.array(values, type=field.type)
    return pa.table(columns, schema=schema)


def description(params: dict[str, list], settings: dict) -> dict:
    """What `sweep.yaml` says the sweep was: a resumed sweep must be the same."""
    return {"params": {n: [v.item() if hasattr(v, "item") else v for v in vals]
                       for n, vals in params.items()}, **settings}


def text_digest(path: Path | None) -> str | None:
    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


class SweepFiles:
    """The streamed tables of one sweep in `out` (see the module's docstring)."""

    def __init__(self, out: Path, params: dict[str, list], settings: dict, contact: bool,
                 resume: bool, robust: bool = False):
        self.out, self.names = Path(out), list(params)
        self.schema = sweep_schema(params, contact, robust)
        self.progress = self.out / PROGRESS
        self.about = description(params, settings)
        self.parts = 0
        if resume:
            self._check_same_sweep(settings)
        elif self.progress.exists():
            raise InputError(f"--out: {self.out} holds an interrupted sweep; --resume "
                             f"{self.out} to go on, or remove it")

    def _check_same_sweep(self, settings: dict) -> None:
        for where in (self.progress / "sweep.yaml", self.out / "sweep.yaml"):
            if where.is_file():
                before = yaml.safe_load(where.read_text()) or {}
                for key, value in settings.items():
                    if before.get(key) != value:
                        raise InputError(f"--resume {self.out}: {key} was {before.get(key)!r} "
                                         f"there, {value!r} now")
                return
        raise InputError(f"--resume {self.out}: no sweep there (no sweep.yaml)")

    def done(self) -> dict[tuple, dict]:
        """The rows already on disk, by point (the finished table's, then the parts')."""
        tables = [self.out / "results.parquet"] if (self.out / "results.parquet").is_file() else []
        tables += sorted(self.progress.glob("part-*.parquet")) if self.progress.is_dir() else []
        rows: dict[tuple, dict] = {}
        for path in tables:
            for row in pq.read_table(path).to_pylist():
                if row.get("status") not in REDO and all(n in row for n in self.names):
                    rows[point_key(row, self.names)] = row
        return rows

    def start(self) -> None:
        self.progress.mkdir(parents=True, exist_ok=True)
        (self.progress / "sweep.yaml").write_text(yaml.safe_dump(self.about, sort_keys=False))
        self.parts = len(list(self.progress.glob("part-*.parquet")))
        self._csv = self.progress / "results.csv"
        if not self._csv.exists():
            with self._csv.open("w", newline="") as fh:
                csv.writer(fh).writerow(self.schema.names)

    def append(self, rows: list[dict]) -> None:
        """One stretch's rows, as they arrive."""
        part = self.progress / f"part-{self.parts:06d}.parquet"
        scratch = part.with_suffix(".tmp")
        pq.write_table(_typed(rows, self.schema), scratch)
        scratch.replace(part)
        self.parts += 1
        with self._csv.open("a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=self.schema.names, extrasaction="ignore").writerows(rows)

    def write_tables(self, staged: Path, rows: list[dict]) -> None:
        """The finished tables, in grid order, into the staging directory."""
        pq.write_table(_typed(rows, self.schema), staged / "results.parquet")
        with (staged / "results.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=self.schema.names, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        clean = [{k: r.get(k) for k in self.schema.names} for r in rows]
        (staged / "points.yaml").write_text(yaml.safe_dump(clean, sort_keys=False,
                                                           allow_unicode=True))
        (staged / "sweep.yaml").write_text(yaml.safe_dump(self.about, sort_keys=False))

    def finish(self) -> None:
        shutil.rmtree(self.progress, ignore_errors=True)
