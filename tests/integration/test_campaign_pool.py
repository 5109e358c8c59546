"""The pool's start-up: workers forked from a fork server that imported and warmed up what a run needs, started
while the campaign's process reads its spec (qsim sweep), with the same results as one process."""

import multiprocessing
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qsim.campaign import NONDETERMINISTIC_COLUMNS, load_spec, run_campaign
from qsim.campaign.backends import make_pool
from qsim.campaign.store import read_rows
from qsim.campaign.worker import worker_info

ROOT = Path(__file__).resolve().parents[2]


def _table(rows):
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC_COLUMNS} for r in rows]


@pytest.mark.skipif("forkserver" not in multiprocessing.get_all_start_methods(),
                    reason="no fork server on this platform (spawned workers)")
def test_workers_fork_from_the_warmed_server_with_no_plant_of_its_own():
    with make_pool(2) as pool:
        infos = [pool.submit(worker_info).result() for _ in range(4)]
    assert len({i["pid"] for i in infos}) == 2, infos
    # the server built its full-stack loop (kernels loaded) before forking; no plant came along with the fork
    assert all(i["preloaded"] for i in infos), infos
    assert all(i["cached_plants"] == 0 for i in infos), infos


def test_cli_sweep_on_2_workers_started_early_gives_the_in_process_table(tmp_path):
    # qsim sweep starts the fork server before it reads the spec; the rows must be those of one process, in run order
    spec = load_spec("montecarlo_path", seeds=4, overrides={"duration": 1.0})
    one = run_campaign(spec, tmp_path / "one", workers=1, quiet=True, figures=False)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "qsim.cli", "sweep", "montecarlo_path", "--seeds", "4", "--set",
                        "duration=1", "--workers", "2", "--out", str(tmp_path / "two"), "--quiet", "--no-figures"],
                       capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    two = read_rows(tmp_path / "two" / "results.csv")
    assert [row["index"] for row in two] == [0, 1, 2, 3]
    assert _table(two) == _table(read_rows(tmp_path / "one" / "results.csv"))
    # not trivially equal: the replicates' noise differs, so a seed or row mix-up would show
    assert len({row["est_position_rms_m"] for row in one.rows}) == 4, one.rows
    assert (tmp_path / "two" / "summary.csv").is_file()


def test_end_imports_skip_what_fails_and_import_the_rest():
    from qsim.campaign.run import _prefetch

    sys.modules.pop("colorsys", None)
    _prefetch(("qsim_no_such_module", "colorsys")).join(timeout=60)
    assert "colorsys" in sys.modules


def test_sweep_freezes_the_heap_only_at_exit_and_once():
    # an exit handler registered before qsim sweep's runs after it: it sees the frozen heap; the live process does not
    code = ("import atexit, gc, sys\n"
            "atexit.register(lambda: print('at exit', gc.get_freeze_count() > 0, flush=True))\n"
            "from qsim.campaign.command import _freeze_at_exit\n"
            "n = atexit._ncallbacks(); _freeze_at_exit(); _freeze_at_exit()\n"
            "print('alive', gc.get_freeze_count(), atexit._ncallbacks() - n, flush=True)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["alive 0 1", "at exit True"], r.stdout
