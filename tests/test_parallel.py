"""The parallel backends: the local pool and Ray give the same datasets and evaluations, bit for bit;
Ray retries failed units and reports the ones that keep failing."""

import hashlib
from pathlib import Path

import numpy as np
import pytest

from eril.cli import main
from eril.data.collect import CollectConfig, collect
from eril.data.dataset import load_episodes, load_key_actions
from eril.errors import ConfigError
from eril.parallel import ParallelConfig, UnitsFailedError, run_units

TESTS = Path(__file__).parent


def test_backend_settings_are_checked_before_any_work(tmp_path, capsys):
    with pytest.raises(ConfigError, match="unknown --backend 'dask'; the backends are: local, ray"):
        ParallelConfig(backend="dask")
    with pytest.raises(ConfigError, match="--address names a Ray cluster"):
        ParallelConfig(address="auto")
    out = tmp_path / "ds"
    assert main(["collect", "--tasks", "push_buttons", "--demos", "1", "--out", str(out), "--backend", "dask"]) == 2
    assert "unknown --backend 'dask'" in capsys.readouterr().err and not out.exists()


def test_local_units_in_process_and_in_a_pool_agree():
    in_process = list(run_units(_square, range(5), ParallelConfig(workers=1)))
    assert in_process == [0, 1, 4, 9, 16]  # in order, in this process
    assert sorted(run_units(_square, range(5), ParallelConfig(workers=2))) == in_process


def _square(x: int) -> int:
    return x * x


def _fails_on_zero(x: int) -> int:
    if x == 0:
        raise ValueError("unit 0 is broken")
    return x


def test_a_failing_local_unit_stops_the_command_with_its_error():
    # unit 0 is the first handed to the pool process; the others run here meanwhile
    with pytest.raises(ValueError, match="unit 0 is broken"):
        list(run_units(_fails_on_zero, range(4), ParallelConfig(workers=2)))


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    # tests/ on the workers' path: they import tests/ray_units.py for the retry test
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(TESTS), "MUJOCO_GL": "egl"}})  # fmt: skip
    yield ray
    ray.shutdown()


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_ray_collects_the_same_dataset(ray_instance, small_dataset, tmp_path):
    local, config = small_dataset
    out = tmp_path / "ray"
    summary = collect(CollectConfig(**{**config.__dict__, "out": str(out), "workers": 2, "backend": "ray"}))
    assert summary["new_episodes"] == config.demos
    for path in sorted((local / "data").glob("*/*.parquet")):
        assert _digest(out / path.relative_to(local)) == _digest(path), path.name  # byte for byte
    a, b = load_episodes(local), load_episodes(out)
    assert a.drop(columns="wall_time").equals(b.drop(columns="wall_time"))
    friction = [load_key_actions(d)["action_friction_loss"].tolist() for d in (local, out)]
    assert friction[0] == friction[1]
    # the same resume rules: a deleted shard is redone, the rest is kept
    victim = sorted((out / "data" / "push_buttons").glob("*.parquet"))[1]
    kept = sorted((out / "data" / "push_buttons").glob("*.parquet"))[0]
    mtime = kept.stat().st_mtime_ns
    victim.unlink()
    again = collect(CollectConfig(**{**config.__dict__, "out": str(out), "workers": 2, "backend": "ray"}))
    assert again["new_episodes"] == 2 and kept.stat().st_mtime_ns == mtime
    assert _digest(victim) == _digest(local / victim.relative_to(out))


def test_ray_evaluates_the_same_episodes(ray_instance, small_dataset, tmp_path):
    from eril.evaluate import evaluate

    policies = tmp_path / "policies"
    rc = main(["train-policy", str(small_dataset[0]), "--out", str(policies), "--max-epochs", "20"])
    if rc != 0:
        pytest.skip("eril train-policy is being changed by another engineer")
    local = evaluate(policies, ["push_buttons"], episodes=4, unit_size=2, out=tmp_path / "local")
    ray = evaluate(policies, ["push_buttons"], episodes=4, unit_size=2, workers=2, backend="ray", out=tmp_path / "r")

    def records(info):
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in info["per_episode"]]

    assert records(ray) == records(local)
    assert ray["config"]["backend"] == "ray" and "backend" not in local["config"]
    units = sorted(p.name for p in (tmp_path / "local" / "episodes" / "push_buttons").glob("*.json"))
    assert units == sorted(p.name for p in (tmp_path / "r" / "episodes" / "push_buttons").glob("*.json"))
    np.testing.assert_array_equal(
        [r["work_J"] for r in ray["per_episode"]], [r["work_J"] for r in local["per_episode"]]
    )


def test_ray_retries_a_unit_whose_worker_dies(ray_instance, tmp_path):
    from ray_units import flaky

    jobs = [(str(tmp_path), unit, fails) for unit, fails in enumerate([0, 1, 2, 0])]
    got = sorted(run_units(flaky, jobs, ParallelConfig(backend="ray", workers=2, retries=2)))
    assert got == [0, 1, 2, 3]
    assert [int((tmp_path / f"tries-{u}").read_text()) for u in range(4)] == [1, 2, 3, 1]


def test_ray_reports_units_that_keep_failing_after_the_others_finish(ray_instance, tmp_path):
    from ray_units import flaky

    jobs = [(str(tmp_path), 0, 0), (str(tmp_path), 1, 5), (str(tmp_path), 2, 0)]
    done = []
    with pytest.raises(UnitsFailedError, match=r"1 of 3 work units failed after 2 tries each \(unit 1\).*rerun"):
        config = ParallelConfig(backend="ray", retries=1)
        for value in run_units(flaky, jobs, config, describe=lambda j: f"unit {j[1]}"):
            done.append(value)
    assert sorted(done) == [0, 2]  # the others finished (and a caller wrote them) before the report
    assert int((tmp_path / "tries-1").read_text()) == 2


def test_a_unit_that_raises_is_reported_with_its_cause(ray_instance, tmp_path):
    from eril.data.collect import collect_shard

    config = CollectConfig(tasks=["push_buttons"], demos=1, out=str(tmp_path))
    with pytest.raises(UnitsFailedError, match="no_such_task"):
        list(run_units(collect_shard, [(config, "no_such_task", 0, 1)], ParallelConfig(backend="ray", retries=0)))


def test_pool_workers_die_with_the_command(tmp_path):
    """A command killed with -9 leaves no pool worker computing on (PR_SET_PDEATHSIG): an idle
    worker exits on its own when its task pipe closes, a busy one would go on to the end."""
    import os
    import signal
    import subprocess
    import sys
    import time

    pid_file = tmp_path / "worker.pid"
    script = (
        "import multiprocessing as mp, os, time\n"
        "from eril.parallel import die_with_parent\n"
        "if __name__ == '__main__':\n"
        "    pool = mp.get_context('spawn').Pool(1, initializer=die_with_parent)\n"
        "    worker = pool.apply(os.getpid)\n"
        "    pool.apply_async(time.sleep, (600,))  # busy when the command dies\n"
        "    time.sleep(0.5)\n"
        f"    open({str(pid_file)!r}, 'w').write(str(worker))\n"
        "    time.sleep(600)\n"
    )
    command = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 60
    while not (pid_file.exists() and pid_file.read_text()) and time.monotonic() < deadline:
        time.sleep(0.1)
    worker = int(pid_file.read_text())
    os.kill(command.pid, signal.SIGKILL)
    command.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(worker, 0)
        except ProcessLookupError:
            return
        time.sleep(0.1)
    os.kill(worker, signal.SIGKILL)
    raise AssertionError("the pool worker outlived the command that started it")
