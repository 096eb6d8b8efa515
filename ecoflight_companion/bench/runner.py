"""The paper's experiment runner: trials in parallel, resumable, one file of records.

The experiment (see `bench.trial` for what one trial is) is a list of
`TrialSpec`s: every energy model x density x speed x trial index. This
module runs the ones not yet done on a process pool (``--workers``) or on a
Dask distributed cluster (``--scheduler``, the optional ``cluster`` extra),
appends each finished trial to ``trials.jsonl`` at once (flushed and
fsynced, so an interrupted run loses at most the trials in flight), and on
``--resume`` skips the trials already in the file. When every pending trial
is done the file is rewritten sorted, so the same seed gives the same file
whatever the order the trials finished in (timing fields aside);
`bench.report` then writes ``summary.md`` and the figures next to it.

"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from tqdm import tqdm

from ecoflight_companion.bench.trial import RunConfig, TrialSpec, record_key, run_trial, warm_up
from ecoflight_companion.errors import EcoFlightError, InputError

TRIALS_FILE = "trials.jsonl"
RUN_FILE = "run.json"
_WORKER_DIED = ("a worker process died (out of memory?); the finished trials are saved, "
                "continue with --resume.")


def trial_specs(run_config: RunConfig, models: Sequence[str], densities: Sequence[float],
                speeds: Sequence[str], trials: int) -> list[TrialSpec]:
    """Every trial of the experiment, trial index first.

    Trial-major order means an interrupted run has covered every
    configuration about equally, not finished some and missed others.
    """
    return [
        TrialSpec(run_config, model, density, speed, trial)
        for trial in range(trials)
        for model in models
        for density in densities
        for speed in speeds
    ]


def sort_key(record: dict) -> tuple:
    """Order of records in the final file: model, density, speed (numbers, then auto), trial."""
    model, density, speed, trial = record_key(record)
    return (model, density, speed == "auto", 0.0 if speed == "auto" else float(speed), trial)


def read_trials(path: Path) -> tuple[list[dict], int]:
    """The records of a trials file and the byte length of its complete lines.

    Only newline-terminated lines count: a torn last line (the run was killed
    while writing it) is ignored, and its trial will simply run again.

    Raises
    ------
    InputError
        When a complete line other than the last is not a JSON record.
    """
    if not path.exists():
        return [], 0
    data = path.read_bytes()
    complete = data[: data.rfind(b"\n") + 1]
    records = []
    for number, line in enumerate(complete.splitlines(), start=1):
        try:
            record = json.loads(line)
            record_key(record)
        except (ValueError, KeyError, TypeError):
            raise InputError(
                f"{path} line {number} is not a trial record; expected one JSON object per line "
                "as ecoflight-bench writes them."
            ) from None
        records.append(record)
    return records, len(complete)


def _dump(record: dict) -> str:
    return json.dumps(record, sort_keys=True, allow_nan=True) + "\n"


class TrialLog:
    """The append-only trials file: one JSON record per line, durable per trial."""

    def __init__(self, path: Path, valid_length: int):
        # Cut a torn last line off before appending after it.
        if path.exists() and path.stat().st_size != valid_length:
            os.truncate(path, valid_length)
        self.path = path
        self._file = path.open("a", encoding="utf-8")

    def append(self, record: dict) -> None:
        """Write one record and make it durable before returning."""
        self._file.write(_dump(record))
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Close the file."""
        self._file.close()


def rewrite_sorted(path: Path, records: Iterable[dict]) -> None:
    """Replace the trials file by its records in `sort_key` order, atomically."""
    temporary = path.with_suffix(".jsonl.tmp")
    with temporary.open("w", encoding="utf-8") as file:
        file.writelines(_dump(r) for r in sorted(records, key=sort_key))
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)


def execute(specs: Sequence[TrialSpec], *, workers: int = 1,
            scheduler: str | None = None) -> Iterator[dict]:
    """Run `run_trial` on every spec; yield the records as they finish (any order).

    Parameters
    ----------
    specs : the trials to run.
    workers : processes of the local pool; 1 runs in this process.
    scheduler : address of a Dask distributed scheduler (``tcp://HOST:8786``);
        when given, the trials run on that cluster and `workers` is ignored.

    Raises
    ------
    InputError
        When `scheduler` is given but dask.distributed is not installed or the
        scheduler cannot be reached.
    """
    if scheduler is not None:
        yield from _execute_dask(specs, scheduler)
    elif workers <= 1:
        if specs:
            warm_up()
        for spec in specs:
            yield run_trial(spec)
    else:
        executor = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker)
        try:
            futures = [executor.submit(run_trial, spec) for spec in specs]
            for future in as_completed(futures):
                yield future.result()
        except BrokenProcessPool:
            raise EcoFlightError(_WORKER_DIED) from None
        finally:
            executor.shutdown(wait=True, cancel_futures=True)


def _init_worker() -> None:
    # Ctrl-C is the parent's to handle: it stops submitting and lets the trials
    # in flight finish, instead of every worker printing a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm_up()


def _execute_dask(specs: Sequence[TrialSpec], scheduler: str) -> Iterator[dict]:
    try:
        from dask.distributed import Client, KilledWorker
        from dask.distributed import as_completed as dask_as_completed
    except ImportError:
        raise InputError(
            f"--scheduler {scheduler} needs dask.distributed; install the optional extra: "
            "pip install 'ecoflight-companion[cluster]'."
        ) from None
    try:
        client = Client(scheduler, timeout=30)
    except (OSError, TimeoutError) as error:
        raise InputError(f"--scheduler {scheduler} could not be reached: {error}.") from None
    try:
        client.run(warm_up)
        # pure=False: a trial is a computation to run, not a value Dask may deduplicate.
        futures = [client.submit(run_trial, spec, pure=False) for spec in specs]
        for future in dask_as_completed(futures):
            yield future.result()
    except KilledWorker:
        raise EcoFlightError(_WORKER_DIED) from None
    finally:
        client.close()


def run_bench(run_config: RunConfig, specs: Sequence[TrialSpec], out: Path, *,
              resume: bool = False, workers: int = 1, scheduler: str | None = None,
              max_trials: int | None = None, progress: bool = True) -> list[dict]:
    """Run the specs not yet in ``out/trials.jsonl``; all the run's records, sorted.

    Raises
    ------
    InputError
        When `out` already holds trials and `resume` is false, or holds a run
        with a different `RunConfig`.
    """
    out.mkdir(parents=True, exist_ok=True)
    trials_path, run_path = out / TRIALS_FILE, out / RUN_FILE
    records, valid_length = read_trials(trials_path)
    if records and not resume:
        raise InputError(
            f"{trials_path} already holds {len(records)} trials; pass --resume to continue "
            "that run or choose another --out."
        )
    if run_path.exists() and (records or resume):
        stored = RunConfig.from_json(json.loads(run_path.read_text(encoding="utf-8")))
        if stored != run_config:
            raise InputError(
                f"{run_path} describes a different run ({stored}); resume it with the same "
                "--seed, --size, --resolution, --clearance, --margin and --algorithms, "
                "or choose another --out."
            )
    run_path.write_text(json.dumps(run_config.to_json(), indent=2) + "\n", encoding="utf-8")

    done = {record_key(r) for r in records}
    pending = [s for s in specs if s.key not in done][:max_trials]
    log = TrialLog(trials_path, valid_length)
    try:
        with tqdm(total=len(pending), unit="trial", desc="ecoflight-bench",
                  disable=not progress, file=sys.stderr, mininterval=1.0) as bar:
            for record in execute(pending, workers=workers, scheduler=scheduler):
                log.append(record)
                records.append(record)
                bar.update()
    finally:
        log.close()
    rewrite_sorted(trials_path, records)
    return sorted(records, key=sort_key)
