"""`uvs compare --scheduler ADDRESS`: the study's closed loops as Dask tasks. Each task runs a
chunk of cases with the same run_case as the local pool, so every row is the same number for
number; the results are put back in CSV order whatever order the tasks finish in."""

from __future__ import annotations

from typing import Callable

from .study import Case, RunResult, Study, cases, run_case

CHUNKS_PER_WORKER = 8  # small enough to balance a slow worker, large enough to hide the overhead


def _run_chunk(study: Study, chunk: list[Case]) -> list[RunResult]:
    return [run_case(study, c) for c in chunk]


def run_study_on_cluster(study: Study, address: str, jobs: int | None = None, retries: int = 2,
                         on_progress: Callable[[int, int], None] | None = None) -> list[RunResult]:
    """Every case of the study on the cluster at ``address`` ('local': a LocalCluster of ``jobs``
    workers), in CSV order. Ctrl-C cancels the tasks still queued or running there."""
    from distributed import as_completed

    from ..cluster import LOCAL, cancel, dask_client

    todo = cases(study)
    with dask_client(address, local_workers=jobs if address == LOCAL else None,
                     allowed_failures=retries if address == LOCAL else None) as client:
        workers = max(1, sum(client.nthreads().values()))
        size = max(1, len(todo) // (CHUNKS_PER_WORKER * workers))
        chunks = [todo[i:i + size] for i in range(0, len(todo), size)]
        shared = client.scatter(study, broadcast=True, hash=False)
        futures = [client.submit(_run_chunk, shared, ch, retries=retries, pure=False) for ch in chunks]
        chunk_of = {f.key: ch for f, ch in zip(futures, chunks)}
        out: dict[int, RunResult] = {}
        try:
            for f in as_completed(futures):
                for r, c in zip(f.result(), chunk_of[f.key]):
                    out[c.index] = r
                if on_progress:
                    on_progress(len(out), len(todo))
        except BaseException:
            cancel(client, futures)
            raise
    return [out[c.index] for c in todo]
