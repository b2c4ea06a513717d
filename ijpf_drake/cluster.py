"""Chunks of a prior or an experiment on a Dask cluster (the ``cluster`` extra).

Recommended use, from the shell (``pip install -e ".[cluster]"`` first)::

    ijpf prior sample --cluster local:8 --grasps 300          # a LocalCluster of 8 processes
    ijpf prior sample --scheduler tcp://10.0.0.5:8786 --grasps 300   # a running scheduler
    ijpf experiment writing --cluster local:2 --seeds 5

or from Python::

    from ijpf_drake import cluster

    with cluster.open_executor(cluster="local:2") as executor:    # None: no cluster
        jacobians = sample_jacobians(config, executor=executor)

The contract:

- :func:`open_executor` yields the Dask client's ``concurrent.futures``
  executor (``Client.get_executor``), which the prior sampler, the grasp
  measurements and :func:`ijpf_drake.experiments.common.run_jobs` take in
  place of their local process pool. What a chunk computes depends only on
  its index and seed, so a cluster gives the same numbers as the local pool
  (tests check this on a two-worker ``LocalCluster``).
- Results come back to the client, which writes every file (the prior's
  chunk files, the measurements, each run's folder), so the workers need no
  shared disk, and a run that is interrupted resumes from what the client
  wrote, wherever the chunks ran.
- A chunk that raises is retried :data:`RETRIES` times (Dask's ``retries``;
  a worker that dies is replaced by Dask's scheduler and its chunks run
  again elsewhere); a chunk that still fails stops the run with an error
  naming the chunk.
- ``--cluster local:N`` starts a ``LocalCluster`` of N worker processes of
  one thread each, on 127.0.0.1, with no dashboard, and each worker's numba
  keeps to ``cpu_count // N`` threads (as the local pool's do);
  ``--scheduler ADDRESS`` connects to a scheduler that runs already (its
  workers started by hand, by dask-jobqueue or on Kubernetes:
  docs/guide.md, "Running on a cluster").
"""

from __future__ import annotations

import contextlib
import os

#: How many times Dask runs a chunk again after it raised.
RETRIES = 2

#: How long :func:`open_executor` waits for a scheduler to answer (s).
CONNECT_TIMEOUT = 20.0

#: How to install the cluster extra.
INSTALL = "pip install -e '.[cluster]'"


def parse_cluster(text: str) -> int:
    """The worker count of a ``--cluster`` value ``local:N`` (N >= 1).

    Raises:
        ValueError: anything else, e.g. ``local:0``, ``local``, ``slurm:4``.
    """
    kind, _, count = str(text).partition(":")
    if kind != "local" or not count.isdigit() or int(count) < 1:
        raise ValueError(f"--cluster must be local:N, N >= 1 worker processes (e.g. local:4); "
                         f"got {text!r} (for a running cluster use --scheduler ADDRESS)")
    return int(count)


def require_distributed() -> None:
    """Raises ValueError (how to install it) where Dask's distributed is missing."""
    try:
        import distributed  # noqa: F401
    except ImportError as error:
        raise ValueError(f"--scheduler and --cluster need Dask's distributed scheduler, "
                         f"which is not installed: {INSTALL}") from error


@contextlib.contextmanager
def open_executor(*, scheduler: str | None = None, cluster: str | None = None,
                  retries: int = RETRIES):
    """The Dask executor of ``scheduler`` or ``cluster`` (see the module doc); None for neither.

    The client, and a LocalCluster this started, close on leaving.

    Raises:
        ValueError: both given, a bad ``cluster``, distributed not installed,
            or a scheduler that does not answer within :data:`CONNECT_TIMEOUT`.
    """
    if scheduler is None and cluster is None:
        yield None
        return
    if scheduler is not None and cluster is not None:
        raise ValueError(f"give a scheduler or a cluster, not both: {scheduler!r}, {cluster!r}")
    require_distributed()
    from distributed import Client, LocalCluster

    local = None
    with contextlib.ExitStack() as stack:
        if cluster is not None:
            workers = parse_cluster(cluster)
            threads = max(1, (os.cpu_count() or 1) // workers)
            local = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, env={"NUMBA_NUM_THREADS": str(threads)}))
            address = local
        else:
            address = scheduler
        try:
            client = stack.enter_context(Client(address, timeout=CONNECT_TIMEOUT))
        except (OSError, TimeoutError) as error:
            raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r} within "
                             f"{CONNECT_TIMEOUT:g} s: {error}") from error
        executor = client.get_executor(pure=False, retries=int(retries))
        executor.retries = int(retries)  # what chunk_failure reports
        executor.cores = sum(client.nthreads().values())  # worker threads, for rates per core
        yield executor


class ChunkFailed(RuntimeError):
    """A chunk of a run that failed (on every try, where the executor retries)."""


def chunk_failure(what: str, error: BaseException, executor=None) -> ChunkFailed:
    """The :class:`ChunkFailed` saying that ``what`` (e.g. ``"prior chunk 3"``) failed,
    on how many tries (``executor.retries``, where :func:`open_executor` made it), and why."""
    tries = 1 + int(getattr(executor, "retries", 0) or 0)
    on = f" on {tries} tries" if tries > 1 else ""
    return ChunkFailed(f"{what} failed{on}: {type(error).__name__}: {error}")
