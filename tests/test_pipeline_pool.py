"""The replay's worker pool runs one BLAS thread per worker and leaves the caller's environment
as it was (uvs_cli.workers)."""

import os
from pathlib import Path

from uvs_cli.pipeline import _worker_pool
from uvs_cli.workers import WORKER_ENV

TARGET = Path(__file__).resolve().parents[1] / "fixtures" / "targets" / "two_face_charuco.yaml"


def test_workers_get_one_blas_thread_and_the_parent_keeps_its_environment():
    before = dict(os.environ)
    with _worker_pool(1, TARGET) as (pool, _):
        seen = {k: pool.submit(os.getenv, k).result(timeout=60) for k in WORKER_ENV}
    assert dict(os.environ) == before
    # the fork server is started once per process: a value the user set before it wins
    assert seen == {k: before.get(k, v) for k, v in WORKER_ENV.items()}
