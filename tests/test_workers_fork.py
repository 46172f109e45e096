"""When replay's workers may be forked from the main process (workers.fork_is_safe)."""

import subprocess
import sys

SCRIPT = """
import threading
import numpy as np
import uvs_cli.replay.run  # imports numpy and OpenCV, then uvs_cli.workers
from uvs_cli import workers
print(workers.fork_is_safe())                  # not allowed: a library caller
workers.allow_fork()
print(workers.fork_is_safe())                  # a fresh process that ran no OpenCV
t = threading.Thread(target=lambda: threading.Event().wait(0.5)); t.start()
print(workers.fork_is_safe())                  # another Python thread runs: it may hold a lock
t.join()
import cv2
cv2.setNumThreads(2)
img = np.random.default_rng(0).integers(0, 255, (600, 800), dtype=np.uint8)
for _ in range(3):
    cv2.GaussianBlur(img, (31, 31), 5)         # OpenCV's parallel_for_ starts its pool
print(workers.fork_is_safe())                  # a child calling OpenCV would hang
"""


def test_fork_only_before_opencv_starts_its_threads():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True", "False", "False"]


PRELOAD = """
import sys
import uvs_cli.replay.run  # imports numpy and OpenCV, then uvs_cli.workers
import uvs_cli.replay.execution as p
from uvs_cli.replay.frames import WORKER_PRELOAD
from uvs_cli import workers
workers.allow_fork()
before = {m for m in WORKER_PRELOAD if m in sys.modules}
ctx = p._mp_context(WORKER_PRELOAD, "ros2")
after = {m for m in WORKER_PRELOAD if m in sys.modules}
print(ctx.get_start_method(), sorted(after - before))
"""


def test_forked_workers_inherit_the_modules_a_first_frame_needs():
    """Forked workers get what the main process imported before the fork: the rosbags store of
    the log's family is imported first (each worker paid ~0.25 s of a core for it on its first
    frame), the other family's store is not."""
    out = subprocess.run([sys.executable, "-c", PRELOAD], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    method, rest = out.stdout.split(" ", 1)
    assert method == "fork"
    imported = eval(rest)  # noqa: S307 - a list literal this test printed
    assert "rosbags.typesys.stores.ros2_humble" in imported
    assert "rosbags.typesys.stores.ros1_noetic" not in imported


NO_MA = """
import sys, tempfile
from pathlib import Path
from uvs_cli.replay.run import ReplayOptions, replay
with tempfile.TemporaryDirectory() as tmp:
    replay(ReplayOptions(Path("fixtures/logs/approach.mcap"), "fixtures/configs/replay_approach.yaml",
                         out=Path(tmp) / "o.mcap", jobs=0))
print("numpy.ma" in sys.modules)
"""


def test_a_replay_does_not_import_numpy_ma():
    """numpy's np.unique, np.intersect1d and np.median import numpy.ma on their first call
    (25 ms before the first frame): a ChArUco replay uses geometry.arrays' instead."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", NO_MA], capture_output=True, text=True, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-1] == "False"


ORDER = """
import sys, tempfile
from pathlib import Path
import cv2
import uvs_cli.replay.execution as p
import uvs_cli.replay.run as run
from uvs_cli import workers
from uvs_cli.config import load_config
from uvs_cli.logs import schemas
workers.allow_fork()
threads = cv2.getNumThreads()
seen = []
mp_context = p._mp_context
def recording(*a, **k):
    ctx = mp_context(*a, **k)
    seen.append((ctx.get_start_method(), schemas.typestore_from_schema.cache_info().currsize,
                 cv2.getNumThreads()))
    return ctx
p._mp_context = recording
root = Path(sys.argv[1])
cfg = load_config(root / "fixtures" / "configs" / "replay_approach.yaml")
with tempfile.TemporaryDirectory() as d:
    s = run.replay(run.ReplayOptions(log=Path(sys.argv[2]), config=cfg,
                                 out=Path(d) / "o.mcap", jobs=2))
print(seen, s.frames, cv2.getNumThreads() == threads)
"""


def test_workers_are_forked_once_the_desired_image_is_found(short_logs):
    """The main process reads the desired image before it forks the workers, so they inherit
    what that warmed up (the log's type store and decoder above all) instead of each building it
    on its first frame; with one OpenCV thread meanwhile, so that the fork stays safe, and the
    caller's thread count back afterwards."""
    from uvs_testing import ROOT, SHORT_FRAMES

    out = subprocess.run([sys.executable, "-c", ORDER, str(ROOT), str(short_logs())], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    seen, frames, restored = out.stdout.rsplit(" ", 2)
    (method, stores, threads), = eval(seen)  # noqa: S307 - a literal this test printed
    assert method == "fork" and stores >= 1 and threads == 1
    assert int(frames) == SHORT_FRAMES and restored.strip() == "True"


IN_PROCESS = """
import sys
import numpy as np
import cv2
cv2.setNumThreads(2)
img = np.random.default_rng(0).integers(0, 255, (600, 800), dtype=np.uint8)
for _ in range(3):
    cv2.GaussianBlur(img, (31, 31), 5)         # OpenCV's pool runs before uvs_cli is imported
import uvs_cli.replay.execution as p
from typer.testing import CliRunner
from uvs_cli.cli import app
seen = []
mp_context = p._mp_context
def recording(*a, **k):
    ctx = mp_context(*a, **k)
    seen.append(ctx.get_start_method())
    return ctx
p._mp_context = recording
codes = [CliRunner().invoke(app, ["replay", sys.argv[1], "-c", sys.argv[2], "-o", sys.argv[3], "-j", "2",
                                  "--force"]).exit_code for _ in range(3)]
print(codes, seen)
"""


def test_the_replay_command_run_inside_a_callers_process_never_forks(short_logs, tmp_path):
    """Only the `uvs` console script may fork the workers. The replay command invoked inside a
    process of the caller's own (a test runner, a notebook) gets the fork server: OpenCV's threads
    may have started there before uvs_cli counted them, and a child forked then hangs in OpenCV."""
    from uvs_testing import ROOT

    cfg = ROOT / "fixtures" / "configs" / "replay_approach.yaml"
    out = subprocess.run([sys.executable, "-c", IN_PROCESS, str(short_logs()), str(cfg), str(tmp_path / "o.mcap")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    codes, seen = out.stdout.strip().split("] ", 1)
    assert codes == "[0, 0, 0" and eval(seen) == ["forkserver"] * 3, out.stdout  # noqa: S307 - printed above
