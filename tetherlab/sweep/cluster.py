"""A sweep's runs on a Dask cluster (`tetherlab sweep ... --engine dask --address
tcp://HOST:8786`): each run a task that needs one `rehearsal` resource, which each worker
declares for the cores a rehearsal wants (`dask worker tcp://HOST:8786 --nthreads 1
--resources rehearsal=1`, one per two cores; docs/sweep.md). Dask's scheduler places the
tasks and runs again elsewhere the task of a worker that is lost; nothing of it is written
here.

On the worker the task writes the scenario's text into a directory of its own, runs the
same lockstep `tetherlab run` the local engine runs (ports free on that machine), and sends
the run directory back as a .tar.gz; here it is unpacked into DIR/runs/<point>/seed-<s>/
and read as the local engine reads it, so that resuming, the statistics and sweep.json are
the local engine's. Ctrl-C sets a Dask Event the tasks watch: each run under way gets one
SIGINT on its worker and comes back interrupted."""

from __future__ import annotations

import io
import shutil
import signal
import subprocess
import tarfile
import tempfile
import time
import uuid
from pathlib import Path

from .local import kept_runs, progress_line, result_of, run_argv, sweep_timing
from .plan import Run

RESOURCE = "rehearsal"
POLL_S = 0.5  # how often a task looks at the stop event, and the client at its signals


def _die_with_parent() -> None:
    """In the run's process before it starts: SIGTERM when the worker's thread that started
    it goes (a worker killed with its machine's processes leaves no rehearsal behind)."""
    import ctypes

    ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def run_on_worker(
    config_name: str,
    config_text: str,
    overrides: dict,
    seed: int,
    n_uavs: int,
    duration_s: float | None,
    stop_event: str,
) -> dict:
    """The task: one run on this worker; {"code", "tar": the run directory and its log as
    .tar.gz bytes (None: the sweep was stopped before it began), "worker"}."""
    from distributed import Event, get_worker

    with tempfile.TemporaryDirectory(prefix="tetherlab-sweep-run-") as tmp:
        config = Path(tmp) / config_name
        config.write_text(config_text)
        d, log = Path(tmp) / "run", Path(tmp) / "run.log"
        stop = Event(stop_event)
        if stop.is_set():  # the sweep was stopped before this run began
            return {"code": None, "tar": None, "worker": get_worker().name}
        with open(log, "w") as logfile:
            p = subprocess.Popen(
                run_argv(config, d, seed, overrides, n_uavs, duration_s),
                stdout=logfile,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
            told = False
            while True:
                try:
                    code = p.wait(timeout=POLL_S)
                    break
                except subprocess.TimeoutExpired:
                    if not told and stop.is_set():
                        p.send_signal(signal.SIGINT)  # one: the run stops cleanly
                        told = True
        buf = io.BytesIO()
        with tarfile.open(fileobj=buf, mode="w:gz") as tar:
            if d.is_dir():
                tar.add(d, arcname="run")
            tar.add(log, arcname="run.log")
        return {"code": code, "tar": buf.getvalue(), "worker": get_worker().name}


def _unpack(data: bytes, r: Run, out: Path) -> None:
    d = r.directory(out)
    d.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=d.parent, prefix=".unpack-") as tmp:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
            # the data filter (Python 3.11.4 on): no path out of tmp, no device files
            kw = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
            tar.extractall(tmp, **kw)
        if d.exists():
            shutil.rmtree(d)
        if (Path(tmp) / "run").is_dir():
            (Path(tmp) / "run").rename(d)
        (Path(tmp) / "run.log").replace(d.parent / f"seed-{r.seed}.log")


def run_sweep_dask(
    config: Path,
    out: Path,
    runs: list[Run],
    n_uavs: int,
    duration_s: float | None,
    address: str,
    log=None,
) -> tuple[list[dict], dict]:
    """The local engine's run_sweep, each run a task on the cluster at `address`."""
    from distributed import Client, Event, wait

    log = log or (lambda line: print(line, flush=True))
    results, todo = kept_runs(runs, out, log)
    stopped: list[int] = []
    old = {
        s: signal.signal(s, lambda signum, _f: stopped.append(signum))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    wall0 = time.monotonic()
    try:
        client = Client(address, timeout="30s")
    except (OSError, TimeoutError) as err:
        for s, h in old.items():
            signal.signal(s, h)
        raise RuntimeError(f"--address {address}: no Dask scheduler answered ({err})") from None
    try:
        tag = uuid.uuid4().hex[:12]
        stop = Event(f"tetherlab-sweep-stop-{tag}", client=client)
        text = Path(config).read_text()
        pending = {
            client.submit(
                run_on_worker,
                Path(config).name,
                text,
                runs[k].point.overrides,
                runs[k].seed,
                n_uavs,
                duration_s,
                stop.name,
                key=f"tetherlab-run-{tag}-{k}",
                resources={RESOURCE: 1},
                pure=False,
            ): k
            for k in todo
        }
        log(f"sweep: {len(pending)} run(s) sent to {address}")
        told = False
        while pending:
            if stopped and not told:
                stop.set()  # every run under way gets its SIGINT on its worker
                told = True
            try:
                finished, _ = wait(list(pending), timeout=POLL_S, return_when="FIRST_COMPLETED")
            except TimeoutError:  # distributed's wait raises where concurrent.futures' returns
                continue
            for f in finished:
                k = pending.pop(f)
                r = runs[k]
                got = f.result() if f.status == "finished" else None  # one transfer
                if got is not None and got["tar"] is None:
                    continue  # stopped before it began: a resume runs it
                if got is not None:
                    _unpack(got["tar"], r, out)
                    res = result_of(r, out, got["code"], bool(stopped))
                    where = got["worker"]
                else:  # the task failed: KilledWorker (its workers kept dying), an error
                    err = f.exception()
                    why = f"on the cluster: {type(err).__name__}: {err}"
                    res = {"point": r.point.name, "seed": r.seed, "status": "failed",
                           "reason": why, "figures": {}, "wall_time_s": None,
                           "resumed": False}  # fmt: skip
                    where = "?"
                if stopped and res["reason"] == "interrupted":
                    continue  # not done: a resume runs it
                results[k] = res  # its wall time: its run.json's, on its worker
                log(progress_line(len(results), len(runs), res, None) + f" on {where}")
        stop.clear()
    finally:
        client.close()
        for s, h in old.items():
            signal.signal(s, h)
    timing = sweep_timing(results, len(runs), wall0, bool(stopped), engine=f"Dask at {address}")
    return [results[k] for k in sorted(results)], timing
