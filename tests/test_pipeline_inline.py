"""replay with jobs=0: every frame in the calling process, no pool, no fork server. For uvs
batch, whose tasks are already one log per process, and whose Dask workers are daemonic
processes, which may not start children. The output is the pool's, number for number."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

from uvs_testing import make_golden


def _replay_in(log: str, cfg: str, out: str, q) -> None:
    from multiprocessing import forkserver

    from uvs_cli.config import load_config
    from uvs_cli.replay.run import ReplayOptions, replay

    try:
        s = replay(ReplayOptions(log=Path(log), config=load_config(Path(cfg)), out=Path(out), jobs=0))
        q.put(("ok", s.frames, forkserver._forkserver._forkserver_pid, len(mp.active_children())))
    except BaseException as exc:  # noqa: BLE001 - reported to the test
        q.put(("error", f"{type(exc).__name__}: {exc}", None, None))


def test_jobs_0_starts_no_process_and_matches_a_pool(tmp_path):
    from uvs_cli.config import load_config
    from uvs_cli.diff import diff_outputs
    from uvs_cli.replay.run import ReplayOptions, replay

    mg = make_golden()
    log = mg.render_log(tmp_path / "short.mcap", n=6).path
    cfg = mg.write_config(tmp_path / "config.yaml", desired="last")
    inline, pooled = tmp_path / "j0.uvs.mcap", tmp_path / "j2.uvs.mcap"
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_replay_in, args=(str(log), str(cfg), str(inline), q), daemon=True)
    p.start()
    result = q.get(timeout=300)
    p.join(60)
    assert result == ("ok", 6, None, 0)  # 6 frames; no fork server, no child process
    replay(ReplayOptions(log=log, config=load_config(cfg), out=pooled, jobs=2))
    res = diff_outputs(inline, pooled, rtol=0.0, atol=0.0)
    assert res.equal, res.message
