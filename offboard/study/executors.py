"""Where a study's runs are flown, behind one interface: ``executor.runs(items)`` takes
(RunSpec, keep_trace) pairs and yields ``(record, RunResult or None)`` for every run as each
finishes (any order, each key once); ``executor.workers`` counts the parallel slots,
``close()`` releases them.

* :class:`LocalExecutor`: this process (1 worker) or a pool of forked processes (default);
  one run a task (a task costs ~0.1 ms here), the document table given to each process at
  its start.
* :class:`DaskExecutor`: a Dask distributed cluster, an existing one (``--scheduler
  tcp://HOST:8786``, e.g. started by dask-jobqueue on Slurm / PBS, docs/scale.md) or a
  LocalCluster started here (``--dask-local N``). A Dask task costs milliseconds of
  scheduler and driver time, so a task is a batch of runs (:mod:`.batching`, ~1.5 s of work,
  shrinking to single runs at the end of the study so no worker idles long); the document
  table is scattered to the workers once; each run's record is streamed back the moment the
  run finishes (a worker event) and also returned with its batch (the record of a lost event
  arrives with the batch). A batch whose worker dies is given to another worker by the
  scheduler (``distributed.scheduler.allowed-failures``); its runs already streamed are not
  stored twice. A batch that raises is retried ``retries`` times.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import uuid
from typing import Iterable, Iterator

from offboard.study.batching import batches
from offboard.study.execute import pack, run_batch, run_slim, set_worker_docs


class LocalExecutor:
    """``workers`` forked processes (1: in this process, no pool)."""

    def __init__(self, workers: int = 2) -> None:
        self.workers = max(1, int(workers))
        self._pool = None

    def runs(self, items: Iterable) -> Iterator:
        docs, slims = pack(list(items))
        if self.workers <= 1 or len(slims) <= 1:
            for slim in slims:
                yield run_batch([slim], docs)[0]
            return
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        self._pool = ctx.Pool(self.workers, initializer=set_worker_docs, initargs=(docs,))
        try:
            yield from self._pool.imap_unordered(run_slim, slims)
        finally:
            self._pool.terminate()  # Ctrl-C or done: no stray workers
            self._pool.join()
            self._pool = None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()

    def describe(self) -> str:
        return f"{self.workers} local process(es)"


def _dask_batch(slims, docs, topic):
    """The Dask task: fly a batch, streaming each record on ``topic`` as its run finishes."""
    from distributed import get_worker

    worker = get_worker()
    return run_batch(slims, docs, emit=lambda rec: worker.log_event(topic, rec))


class DaskExecutor:
    """Runs on a Dask distributed cluster through ``client`` (see :func:`dask_executor`);
    ``tasks_per_worker`` and ``batch_s`` shape the batches (:func:`.batching.batches`)."""

    def __init__(self, client, cluster=None, retries: int = 2, owns_client: bool = False,
                 tasks_per_worker: int = 4, batch_s: float = 1.5) -> None:
        self.client = client
        self.cluster = cluster  # started here: closed by close()
        self.owns_client = owns_client or cluster is not None
        self.retries = retries
        self.tasks_per_worker = tasks_per_worker
        self.batch_s = batch_s

    @property
    def workers(self) -> int:
        return max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))

    def runs(self, items: Iterable) -> Iterator:
        docs, slims = pack(list(items))
        if not slims:
            return
        groups = batches(slims, self.workers, self.tasks_per_worker, self.batch_s)
        inbox: queue.Queue = queue.Queue()  # ("rec", record) from the stream, ("done", future)
        topic = f"fqlsni-study-{uuid.uuid4().hex}"
        self.client.subscribe_topic(topic, lambda event: inbox.put(("rec", event[1])))
        futures = []
        try:
            [docs_f] = self.client.scatter([docs], broadcast=True, hash=False)  # a key of its own
            futures = self.client.map(_dask_batch, groups, docs=docs_f, topic=topic, retries=self.retries,
                                      key=[f"runs-{g[0].spec.key}-{len(g)}" for g in groups])
            for f in futures:
                f.add_done_callback(lambda f: inbox.put(("done", f)))
            seen: set[str] = set()
            pending = len(futures)
            while pending:
                kind, got = inbox.get()
                if kind == "rec":
                    if got["key"] not in seen:
                        seen.add(got["key"])
                        yield got, None
                    continue
                pending -= 1
                for rec, trace in got.result():  # a failed batch raises here
                    if rec["key"] not in seen:
                        seen.add(rec["key"])
                        yield rec, trace
        finally:
            self.client.cancel([f for f in futures if not f.done()])
            self.client.unsubscribe_topic(topic)

    def close(self) -> None:
        if self.owns_client:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def describe(self) -> str:
        where = "LocalCluster" if self.cluster is not None else self.client.scheduler.address
        return f"Dask ({where}, {self.workers} worker thread(s))"


def dask_executor(scheduler: str | None = None, local_workers: int | None = None) -> DaskExecutor:
    """Connect to ``scheduler`` or start a LocalCluster of ``local_workers`` single-threaded
    worker processes (the runs are pure Python: one thread per process)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:  # the optional extra
        raise ValueError("the Dask executor needs `pip install 'fqlsni[dask]'` (dask[distributed])") from exc
    if scheduler:
        return DaskExecutor(Client(scheduler), owns_client=True)
    cluster = LocalCluster(n_workers=int(local_workers or 1), threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return DaskExecutor(Client(cluster), cluster)


def make_executor(workers: int = 2, dask_local: int | None = None, scheduler: str | None = None):
    """The executor of the study options: --scheduler, else --dask-local, else --workers."""
    if scheduler or dask_local:
        return dask_executor(scheduler, dask_local)
    return LocalExecutor(workers)
