"""Two processes joined by jax.distributed on loopback (one CPU device each) train what one
process trains on two forced host devices; bad process requests are refused first."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from pgjax.distributed import check_request

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("distributed")

FLAGS = ["--algo", "ppo", "--seeds", "4", "--steps", str(4 * 4 * 32), "--quiet",
         "--devices", "2", "--set", "num_envs=4", "num_steps=32", "eval_episodes=2"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(extra)
    return env


@pytest.fixture(scope="module")
def one_process(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run of one process on two forced host devices."""
    one = tmp_path_factory.mktemp("distributed") / "one"
    subprocess.run([sys.executable, "-m", "pgjax.cli", "train", *FLAGS, "--out", str(one)],
                   env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=2"),
                   check=True, capture_output=True, timeout=1800)
    return one


def test_two_processes_on_loopback_equal_two_devices_in_one(one_process: Path,
                                                            tmp_path: Path) -> None:
    one = one_process
    two = tmp_path / "two"
    outs = _two_processes([*FLAGS, "--out", str(two)], _free_port())
    assert (two / "metrics.jsonl").read_bytes() == (one / "metrics.jsonl").read_bytes()
    assert sorted(p.name for p in (two / "policy").iterdir()) == [f"run-{i}" for i in range(4)]
    assert "greedy return" in outs[0][0] and "greedy return" not in outs[1][0]  # process 0 reports


@pytest.mark.slow  # two more processes; the default set: the two-process run above and a
# sharded checkpoint resumed on one and four devices (test_devices.py)
def test_two_processes_resume_the_checkpoint_of_one(one_process: Path, tmp_path: Path
                                                    ) -> None:
    one = one_process
    # both processes resume the shared checkpoint of the one-process run, cut after 2 of 4
    cut = tmp_path / "cut"
    shutil.copytree(one, cut)
    for step in (3, 4):
        shutil.rmtree(cut / "checkpoints" / str(step))
    _two_processes(["--resume", str(cut), "--quiet", "--devices", "2"], _free_port())
    assert (cut / "metrics.jsonl").read_bytes() == (one / "metrics.jsonl").read_bytes()


@pytest.mark.slow  # two more processes (about 25 s)
def test_sigterm_to_one_process_stops_both_at_a_checkpoint(tmp_path: Path) -> None:
    import signal
    import time

    # a pause after each chunk (a module given to --import): the signal comes mid-run
    from run_procs import SLOW_CHUNKS, first_chunk_written

    (tmp_path / "slow_chunks.py").write_text(SLOW_CHUNKS)
    out, port = tmp_path / "run", _free_port()
    flags = [*FLAGS, "--steps", str(8 * 4 * 32), "--import", "slow_chunks", "--out", str(out)]
    procs = [subprocess.Popen(
        [sys.executable, "-m", "pgjax.cli", "train", *flags, "--coordinator",
         f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)],
        env=_env(PYTHONPATH=str(tmp_path)), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True) for i in range(2)]
    try:
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline and not first_chunk_written(out):
            time.sleep(0.05)
        procs[1].send_signal(signal.SIGTERM)  # the scheduler stops one host
        outs = [p.communicate(timeout=300) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [130, 130], [e[-2000:] for _, e in outs]
    assert "SIGTERM" in outs[1][1]
    summary = (out / "summary.json").read_text()
    assert '"interrupted"' in summary and (out / "checkpoints").is_dir()


def _two_processes(args: list[str], port: int) -> list[tuple[str, str]]:
    procs = [subprocess.Popen(
        [sys.executable, "-m", "pgjax.cli", "train", *args, "--coordinator",
         f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", str(i)], env=_env(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    try:
        outs = [p.communicate(timeout=1800) for p in procs]
    finally:
        for p in procs:
            p.kill()
    for p, (_, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err[-3000:]
    return outs


@pytest.mark.parametrize("request_, message", [
    (("127.0.0.1:1234", 2, 2), "process_id=2 is not allowed: the 2 processes are 0 .. 1"),
    (("127.0.0.1:1234", 2, -1), "process_id=-1 is not allowed"),
    (("127.0.0.1", 2, 0), "coordinator='127.0.0.1' is not allowed: HOST:PORT"),
    (("127.0.0.1:1234", 0, 0), "num_processes=0 is not allowed"),
])
def test_bad_process_requests_are_refused(request_: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(".", r"\.")):
        check_request(*request_)


def test_the_cli_refuses_a_process_id_out_of_range_before_connecting(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "pgjax.cli", "train", "--out",
                           str(tmp_path / "r"), "--coordinator", "127.0.0.1:1", "--num-processes",
                           "2", "--process-id", "5"], capture_output=True, text=True, timeout=600,
                          env=_env())
    assert done.returncode == 2 and "process_id=5 is not allowed" in done.stderr
    assert not (tmp_path / "r").exists()
