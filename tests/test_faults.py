"""Run folders under attack and under faults: crafted folders that point outside
themselves, flipped bits, edited settings, two runs racing for one folder, a full disk,
SIGTERM, bad seeds, divergence without gradients and the clean errors in place of
tracebacks. Each case asserts the outcome a user should see (issue 20).

Every training run here has the settings of ``test_runs.RUNS["ppo"]``, so the programs
come from the shared compilation cache; most cases need no training at all (a copy of
one finished run, crafted)."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
from run_procs import SLOW_CHUNKS, signal_after_first_chunk

import pgjax
from pgjax.cli import main
from pgjax.integrity import (
    MANIFEST,
    FolderBusyError,
    FolderLock,
    IntegrityError,
    write_manifest,
)
from pgjax.planner import plan, resumed_spec, run
from pgjax.runs import (
    AlreadyCompleteError,
    checkpoint_problem,
    checkpoint_steps,
    discard_replaced,
    load_checkpoint,
)
from pgjax.spec import RunSpec
from pgjax.trainer import NonFiniteError

# its module-scoped fixtures are made once: every test here on one xdist worker
pytestmark = pytest.mark.xdist_group("faults")

PPO = dict(num_envs=4, num_steps=32, total_steps=4 * 4 * 32, num_minibatches=2, num_epochs=2,
           eval_episodes=3)


def _train(out: Path, **more: Any) -> pgjax.Result:
    return pgjax.train("CartPole-v1", "ppo", out=out, num_chunks=4, **PPO, **more)


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[pgjax.Result, Path]:
    """One finished four-chunk run (checkpoints 2, 3 and 4 kept) and its folder."""
    path = tmp_path_factory.mktemp("finished") / "run"
    return _train(path), path


def _copy(src: Path, dst: Path, interrupted: bool = False) -> Path:
    """A copy of a run folder; ``interrupted``: as if stopped after its last checkpoint,
    before its policies and summary were written (so a resume has work to do)."""
    shutil.copytree(src, dst, symlinks=True)
    if interrupted:
        shutil.rmtree(dst / "policy")
        (dst / "summary.json").write_text(json.dumps({"status": "interrupted"}))
    return dst


def _flip(file: Path, at: float = 0.5) -> None:
    data = bytearray(file.read_bytes())
    data[int(len(data) * at)] ^= 0x10
    file.write_bytes(bytes(data))


def _snapshot(root: Path) -> dict[str, tuple[str, int, bytes | str]]:
    """Every entry below ``root``: its kind, modification time and contents (a run's
    ``.pgjax-lock``, which records its holder, aside)."""
    out = {}
    for top, dirs, files in os.walk(root):
        for name in (*dirs, *files):
            if name == ".pgjax-lock":
                continue
            p = Path(top) / name
            st = p.lstat()
            kind = "link" if p.is_symlink() else "dir" if p.is_dir() else "file"
            body: bytes | str = os.readlink(p) if kind == "link" else \
                (p.read_bytes() if kind == "file" else b"")
            out[str(p.relative_to(root))] = (kind, st.st_mtime_ns, body)
    return out


_WATCHED: list[tuple[str, list[str]]] = []


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if not _WATCHED or not event.startswith(("open", "os.", "shutil.")):
        return
    for arg in args:
        if isinstance(arg, str | bytes | os.PathLike):
            try:
                text = os.path.abspath(os.fsdecode(arg))
            except (TypeError, ValueError):
                continue
            for root, seen in _WATCHED:
                if text == root or text.startswith(root + os.sep):
                    seen.append(f"{event} {text}")


sys.addaudithook(_audit)


class Outside:
    """A folder beside the run folders that nothing may touch: while ``untouched`` is
    active, every Python-level open, write, rename, removal or listing of a path in it is
    recorded (``sys.addaudithook``), and its files are compared before and after."""

    def __init__(self, root: Path):
        self.root = root
        root.mkdir()
        (root / "secret.txt").write_text("do not read\n")
        (root / "important.py").write_text("print('keep me')\n")
        (root / "folder").mkdir()
        (root / "folder" / "data.bin").write_bytes(b"\x00" * 64)

    @contextlib.contextmanager
    def untouched(self) -> Iterator[list[str]]:
        before = _snapshot(self.root)
        seen: list[str] = []
        watch = _Inotify([self.root, *(p for p in self.root.rglob("*") if p.is_dir())])
        _WATCHED.append((os.path.realpath(self.root), seen))
        try:
            yield seen
        finally:
            _WATCHED.pop()
            events = watch.close()
        assert events == [], events  # no system call opened, read, wrote or moved anything
        assert _snapshot(self.root) == before
        assert seen == [], seen


class _Inotify:
    """Linux inotify on some folders: every open, read, write, attribute change, creation,
    deletion or move of an entry in them, by any code of this process (XLA's and orbax's
    C++ too) or another; an empty record where inotify is missing."""

    MASK = 0xFFF  # IN_ALL_EVENTS

    def __init__(self, folders: list[Path]):
        import ctypes
        import ctypes.util

        self.names: dict[int, str] = {}
        self.fd = -1
        try:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            self.fd = libc.inotify_init1(os.O_NONBLOCK)
        except (OSError, AttributeError):
            return
        for folder in folders:
            wd = libc.inotify_add_watch(self.fd, os.fsencode(folder), self.MASK)
            if wd >= 0:
                self.names[wd] = str(folder)

    def close(self) -> list[str]:
        import struct

        if self.fd < 0:
            return []
        data = b""
        with contextlib.suppress(BlockingIOError):
            while chunk := os.read(self.fd, 1 << 16):
                data += chunk
        os.close(self.fd)
        events, i = [], 0
        while i + 16 <= len(data):
            wd, mask, _, n = struct.unpack_from("iIII", data, i)
            name = data[i + 16:i + 16 + n].rstrip(b"\0").decode()
            i += 16 + n
            if mask & self.MASK:
                events.append(f"{self.names.get(wd, wd)}/{name}: {mask:#x}")
        return events


# --------------------------------------------------------------------------- containment


@pytest.mark.parametrize("name", ["../../../../etc/passwd", "ABSOLUTE", "..", "sub/greedy"])
def test_policy_json_cannot_name_a_file_outside_its_folder(
        finished: tuple[pgjax.Result, Path], tmp_path: Path, name: str) -> None:
    outside = Outside(tmp_path / "outside")
    run_dir = _copy(finished[1], tmp_path / "run")
    policy = run_dir / "policy" / "run-0"
    info = json.loads((policy / "policy.json").read_text())
    info["files"]["greedy"] = str(outside.root / "secret.txt") if name == "ABSOLUTE" else name
    (policy / "policy.json").write_text(json.dumps(info))
    with outside.untouched():
        with pytest.raises(IntegrityError, match="policy.json"):  # its checksum first
            pgjax.load_policy(run_dir)
        write_manifest(policy)  # a manifest made to agree: the name itself is refused
        with pytest.raises(IntegrityError, match=r"files.greedy=.*not allowed: a plain"):
            pgjax.load_policy(run_dir)
        assert main(["eval", str(run_dir), "--episodes", "1"]) == 2


def test_links_in_a_run_folder_are_refused_not_followed(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    outside = Outside(tmp_path / "outside")
    # the policy folder a link to elsewhere: a resume would write params.npz there
    a = _copy(finished[1], tmp_path / "a", interrupted=True)
    (a / "policy").symlink_to(outside.root / "folder", target_is_directory=True)
    # a checkpoint step that is a link: not a checkpoint, and refused by a resume
    b = _copy(finished[1], tmp_path / "b", interrupted=True)
    (b / "checkpoints" / "9").symlink_to(outside.root / "folder")
    # metrics.jsonl a link to a file elsewhere: a resume would rewrite it
    c = _copy(finished[1], tmp_path / "c", interrupted=True)
    (c / "metrics.jsonl").unlink()
    (c / "metrics.jsonl").symlink_to(outside.root / "important.py")
    # a saved policy whose program is a link
    d = _copy(finished[1], tmp_path / "d")
    program = d / "policy" / "run-0" / "greedy.jaxexport"
    program.unlink()
    program.symlink_to(outside.root / "secret.txt")
    # W&B's folder a link to elsewhere: a resume with --wandb would write there
    f = _copy(finished[1], tmp_path / "f", interrupted=True)
    (f / "wandb").symlink_to(outside.root / "folder", target_is_directory=True)
    # a run folder that is itself a link, resumed or overwritten
    e = tmp_path / "e"
    e.symlink_to(outside.root, target_is_directory=True)
    with outside.untouched():
        with pytest.raises(ValueError, match=r"policy' is a symbolic link"):
            pgjax.train(resume=a)
        assert 9 not in checkpoint_steps(b / "checkpoints")
        with pytest.raises(ValueError, match=r"checkpoints/9' is a symbolic link"):
            pgjax.train(resume=b)
        assert main(["train", "--resume", str(c), "--quiet"]) == 2
        assert "metrics.jsonl' is a symbolic link" in capsys.readouterr().err
        with pytest.raises(IntegrityError, match="symbolic link"):
            pgjax.load_policy(d)
        with pytest.raises(ValueError, match=r"wandb' is a symbolic link"):
            pgjax.train(resume=f)
        with pytest.raises(ValueError, match="is a symbolic link"):
            pgjax.train(resume=e)
        with pytest.raises(ValueError, match="is a symbolic link"):
            _train(e, overwrite=True)


def test_a_replaced_marker_naming_another_folder_removes_nothing(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    outside = Outside(tmp_path / "run.replaced-20260101-000000-000000")  # named as one
    (outside.root / ".pgjax-run").write_text("{}")  # and marked as a run
    run_dir = _copy(finished[1], tmp_path / "run")
    with outside.untouched():
        for named in (str(outside.root), "../outside", outside.root.name):
            for marker in (named + "\n", json.dumps({"moved": named})):
                (run_dir / ".replaced").write_text(marker)
                line = discard_replaced(run_dir)  # as a resumed run calls it
                assert line is not None and "left for you to remove" in line, line
                assert not (run_dir / ".replaced").exists()


def test_overwrite_then_completion_removes_exactly_the_run_it_moved(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    run_dir = _copy(finished[1], tmp_path / "run")
    lines: list[str] = []
    run(plan(RunSpec(settings={**PPO}, num_chunks=4, out=run_dir, overwrite=True)),
        notify=lines.append)
    assert len(lines) == 1 and "is moved to" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # the moved run is gone
    assert (run_dir / "metrics.jsonl").read_bytes() == \
        (finished[1] / "metrics.jsonl").read_bytes()


def test_overwrite_moves_only_a_folder_a_run_marked(tmp_path: Path) -> None:
    project = tmp_path / "project"
    project.mkdir()
    (project / "config.json").write_text('{"env": "CartPole-v1", "algo": "ppo"}')
    (project / "important.py").write_text("print('keep me')\n")
    before = _snapshot(tmp_path)
    for overwrite in (True, False):
        with pytest.raises(ValueError, match=r"is not empty: .*config\.json, important\.py"):
            _train(project, overwrite=overwrite)
    assert _snapshot(tmp_path) == before  # nothing moved, nothing written


# --------------------------------------------------------------------------- integrity


def test_a_bit_flip_anywhere_in_a_checkpoint_is_found_and_named(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    result, src = finished
    steps = checkpoint_steps(src / "checkpoints")
    assert steps == [2, 3, 4]
    newest = src / "checkpoints" / "4"
    files = sorted(p.relative_to(newest) for p in newest.rglob("*")
                   if p.is_file() and p.name != MANIFEST)
    assert len(files) >= 5  # orbax's metadata, the arrays' store, the settings
    abstract = jax.eval_shape(lambda: result.trainer.init(jax.random.key(0), result.hparams))
    for i, rel in enumerate(files):
        run_dir = _copy(src, tmp_path / f"c{i}")
        _flip(run_dir / "checkpoints" / "4" / rel)
        problem = checkpoint_problem(run_dir / "checkpoints" / "4", True)
        assert problem is not None and str(rel) in problem, (rel, problem)
        _, _, meta, step = load_checkpoint(run_dir / "checkpoints", abstract,
                                           require_manifest=True)
        assert step == 3 and meta["skipped_steps"] == [4]
        assert str(rel) in meta["skipped_why"][0]
        shutil.rmtree(run_dir)


def test_a_bit_flip_anywhere_in_a_saved_policy_is_found_and_named(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    src = finished[1]
    names = sorted(p.name for p in (src / "policy" / "run-0").iterdir() if p.name != MANIFEST)
    assert names == ["greedy.jaxexport", "params.npz", "policy.json", "sample.jaxexport"]
    for i, name in enumerate(names):
        run_dir = _copy(src, tmp_path / f"p{i}")
        _flip(run_dir / "policy" / "run-0" / name)
        with pytest.raises(IntegrityError, match=name.replace(".", r"\.")):
            pgjax.load_policy(run_dir)
        assert main(["eval", str(run_dir), "--episodes", "1"]) == 2
        assert name in capsys.readouterr().err
    run_dir = _copy(src, tmp_path / "evaluated")  # pgjax eval of the policy folder itself
    assert main(["eval", str(run_dir / "policy" / "run-0"), "--episodes", "1"]) == 0
    assert (run_dir / "policy" / "run-0" / "eval.json").is_file()
    pgjax.load_policy(run_dir)  # a file added beside a policy is never read as part of it
    run_dir = _copy(src, tmp_path / "cut")  # a truncated program: named, no struct.error
    program = run_dir / "policy" / "run-0" / "greedy.jaxexport"
    program.write_bytes(program.read_bytes()[:100])
    with pytest.raises(IntegrityError, match="greedy.jaxexport' has 100 bytes"):
        pgjax.load_policy(run_dir)
    (run_dir / "policy" / "run-0" / MANIFEST).unlink()  # and without its manifest
    with pytest.raises(IntegrityError, match="no pgjax-manifest.json"):
        pgjax.load_policy(run_dir)


def test_a_resume_falls_back_to_the_newest_checkpoint_that_verifies_and_says_so(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    whole, src = finished
    run_dir = _copy(src, tmp_path / "run", interrupted=True)
    _flip(_largest(run_dir / "checkpoints" / "4"))
    lines: list[str] = []
    resumed = run(plan(resumed_spec(run_dir, {})), notify=lines.append)
    assert len(lines) == 1 and "checkpoint 4:" in lines[0] and \
        "resuming from checkpoint 3, the newest that verifies" in lines[0], lines
    assert (run_dir / "damaged-checkpoints").is_dir()  # kept, out of the way
    assert (run_dir / "metrics.jsonl").read_bytes() == (src / "metrics.jsonl").read_bytes()
    assert all(np.array_equal(resumed.metrics[k], whole.metrics[k], equal_nan=True)
               for k in whole.metrics)
    assert checkpoint_steps(run_dir / "checkpoints")[-1] == 4


def _largest(folder: Path) -> Path:
    return max((p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST),
               key=lambda p: p.stat().st_size)


def test_a_resume_with_edited_settings_is_refused_naming_both_values(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    run_dir = _copy(finished[1], tmp_path / "run", interrupted=True)
    config = json.loads((run_dir / "config.json").read_text())
    lr = config["learning_rate"]
    config["learning_rate"] = 0.5
    (run_dir / "config.json").write_text(json.dumps(config))
    before = _snapshot(run_dir)
    with pytest.raises(ValueError, match=rf"config.json has learning_rate=0.5 but the "
                                         rf"checkpoint was trained with learning_rate={lr}"):
        pgjax.train(resume=run_dir)
    assert _snapshot(run_dir) == before


def test_a_finished_run_resumed_is_already_complete_and_unchanged(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = _copy(finished[1], tmp_path / "run")
    before = _snapshot(run_dir)
    with pytest.raises(AlreadyCompleteError, match="already complete"):
        pgjax.train(resume=run_dir)
    assert main(["train", "--resume", str(run_dir), "--quiet"]) == 0
    assert "already complete" in capsys.readouterr().err
    assert _snapshot(run_dir) == before


def test_a_run_killed_before_its_first_checkpoint_says_so(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / ".pgjax-run").write_text("{}")
    (run_dir / "config.json").write_text(json.dumps({"env": "CartPole-v1", "algo": "ppo"}))
    (run_dir / "checkpoints").mkdir()
    (run_dir / "checkpoints" / "1.orbax-checkpoint-tmp-123").mkdir()
    with pytest.raises(ValueError, match="stopped before its first checkpoint"):
        pgjax.train(resume=run_dir)


# --------------------------------------------------------------------------- one writer


def test_two_runs_started_together_on_one_folder_one_runs_one_is_refused(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import pgjax.runs

    # Both runs are held just before they lock the folder, then let go together: the
    # worst moment (both have checked the empty folder).
    run_dir, start = tmp_path / "run", threading.Barrier(2, timeout=120)
    real = pgjax.runs.FolderLock

    def together(folder: Path, what: str) -> FolderLock:
        if threading.current_thread() is not threading.main_thread():
            with contextlib.suppress(threading.BrokenBarrierError):
                start.wait()
        return real(folder, what)

    monkeypatch.setattr(pgjax.runs, "FolderLock", together)
    outcomes: list[Any] = []

    def one() -> None:
        try:
            outcomes.append(_train(run_dir))
        except Exception as exc:  # noqa: BLE001
            outcomes.append(exc)

    threads = [threading.Thread(target=one) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    refused = [o for o in outcomes if isinstance(o, Exception)]
    assert len(refused) == 1 and len(outcomes) == 2, outcomes
    assert isinstance(refused[0], FolderBusyError), refused[0]
    assert "is in use by another run" in str(refused[0])
    for name in ("metrics.jsonl", "metrics.csv"):  # the folder is the solo run's, bitwise
        assert (run_dir / name).read_bytes() == (finished[1] / name).read_bytes()
    steps = checkpoint_steps(run_dir / "checkpoints")
    assert steps == [2, 3, 4] and all(checkpoint_problem(run_dir / "checkpoints" / str(s),
                                                         True) is None for s in steps)


def test_two_pgjax_train_processes_on_one_folder_exactly_one_runs(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    flags = ["train", "--algo", "ppo", "--steps", str(PPO["total_steps"]), "--quiet", "--set",
             *(f"{k}={v}" for k, v in PPO.items() if k != "total_steps"), "--out", str(run_dir)]
    procs = [subprocess.Popen([sys.executable, "-m", "pgjax.cli", *flags],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], [e[-1500:] for _, e in outs]
    err = next(e for p, (_, e) in zip(procs, outs, strict=True) if p.returncode == 2)
    assert "is in use by another run" in err or "already holds a run" in err, err
    assert (run_dir / "metrics.jsonl").read_bytes() == (finished[1] / "metrics.jsonl").read_bytes()
    resumed = _copy(run_dir, tmp_path / "again", interrupted=True)  # and it resumes
    pgjax.train(resume=resumed)
    assert (resumed / "metrics.jsonl").read_bytes() == (run_dir / "metrics.jsonl").read_bytes()


def test_a_kill_between_a_checkpoint_and_its_manifest_leaves_one_that_verifies(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import pgjax.runs

    real, calls = pgjax.runs.write_manifest, []

    def killed(folder: Path, extra: Any = None) -> Path:  # the process dies at checkpoint 3
        calls.append(folder.name)
        if folder.name == "3":
            raise SystemExit("killed")
        return real(folder, extra)

    monkeypatch.setattr(pgjax.runs, "write_manifest", killed)
    run_dir = tmp_path / "run"
    with pytest.raises(SystemExit):
        _train(run_dir, keep_checkpoints=1)
    monkeypatch.undo()
    assert checkpoint_steps(run_dir / "checkpoints") == [2, 3]  # 2 kept until 3 verifies
    assert checkpoint_problem(run_dir / "checkpoints" / "3", True) is not None
    lines: list[str] = []
    run(plan(resumed_spec(run_dir, {}, keep_checkpoints=1)), notify=lines.append)
    assert len(lines) == 1 and "resuming from checkpoint 2" in lines[0], lines
    assert (run_dir / "metrics.jsonl").read_bytes() == (finished[1] / "metrics.jsonl").read_bytes()
    assert checkpoint_steps(run_dir / "checkpoints") == [4]


def test_a_held_folder_is_refused_at_once_and_a_dead_holders_lock_is_free(
        tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pgjax.integrity import FolderLock; "
        f"FolderLock(__import__('pathlib').Path({str(run_dir)!r}), 'x'); "
        "print('held', flush=True); time.sleep(600)")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderBusyError, match=rf"in use by another run \(process "
                                                   rf"{holder.pid}\)"):
            FolderLock(run_dir, f"out={str(run_dir)!r}")
        with pytest.raises(FolderBusyError):
            _train(run_dir)
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    FolderLock(run_dir, "out").release()  # the kernel dropped the dead holder's lock


# --------------------------------------------------------------------------- clean errors


def test_bad_folders_are_refused_before_anything_is_written(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases = {
        afile / "sub": "is inside .*afile', a file",
        tmp_path / ("x" * 300): "has 300 bytes; this file system allows 255",
        Path(str(tmp_path) + "/" + "/".join(["d" * 200] * 20)):
            "its checkpoints need it to have at most",
    }
    for out, message in cases.items():
        with pytest.raises(ValueError, match=message):
            _train(out)
    import pgjax.integrity

    def denied(*args: Any, **kwargs: Any) -> int:
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(pgjax.integrity.os, "open", denied)  # a read-only folder
    with pytest.raises(ValueError, match="cannot write in .*Permission denied"):
        _train(tmp_path / "ro")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "ro"]
    assert sorted(p.name for p in (tmp_path / "ro").iterdir()) == []


def test_a_full_disk_mid_run_keeps_every_row_and_resumes_bitwise(
        finished: tuple[pgjax.Result, Path], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import pgjax.runs

    real, calls = pgjax.runs.append_text, []

    def no_space(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def filling(path: Path, text: str) -> None:  # the third chunk's rows meet a full disk
        calls.append(path.name)
        if path.name == "metrics.jsonl" and calls.count("metrics.jsonl") == 3:
            with monkeypatch.context() as m:
                m.setattr(pgjax.runs.os, "fsync", no_space)
                real(path, text)
        real(path, text)

    monkeypatch.setattr(pgjax.runs, "append_text", filling)
    run_dir = tmp_path / "run"
    with pytest.raises(OSError, match=r"No space left on device; every metric row .* is "
                                      r"kept: .* pgjax train --resume"):
        _train(run_dir)
    monkeypatch.undo()
    resumed = pgjax.train(resume=run_dir)
    assert (run_dir / "metrics.jsonl").read_bytes() == \
        (finished[1] / "metrics.jsonl").read_bytes()
    assert np.array_equal(resumed.eval_returns, finished[0].eval_returns)


def test_seeds_that_would_wrap_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    for seed, seeds in ((2**32, 1), (2**32 - 3, 4), (9223372036854775807, 1)):
        with pytest.raises(ValueError, match=r"seed=.* is not allowed: an integer in "
                                             rf"\[0, {2**32 - seeds}\]"):
            RunSpec(seed=seed, num_seeds=seeds)
    RunSpec(seed=2**32 - 4, num_seeds=4)  # the largest that fits
    assert main(["train", "--seed", "9223372036854775807", "--quiet"]) == 2
    assert "is not allowed" in capsys.readouterr().err


def test_settings_and_names_give_their_messages() -> None:
    from pgjax.envs.corridor import ShortCorridor

    with pytest.raises(ValueError, match=r"learning_rate=inf is not allowed: a finite "
                                         r"number in \(0, inf\)"):
        plan(RunSpec(settings={"learning_rate": float("inf")}))
    with pytest.raises(ValueError, match=r"total_steps=1e\+30 is not allowed: it makes .* "
                                         r"at most 2,147,483,647"):
        plan(RunSpec(settings={"total_steps": 1e30}))
    with pytest.raises(ValueError, match=r"an integer in \[1, inf\) below 2\*\*63"):
        plan(RunSpec(settings={"total_steps": 10**30}))
    with pytest.raises(ValueError, match=r"sweep=\{'learning_rate': 0.001\} is not allowed"):
        pgjax.train("CartPole-v1", "ppo", sweep={"learning_rate": 1e-3})
    with pytest.raises(ValueError, match="'CartPole-v1' is already registered"):
        pgjax.register("CartPole-v1", pgjax.env_factory(ShortCorridor))


def test_an_environment_that_changes_a_shape_points_to_check_env() -> None:
    from test_envs import _Misbehaving

    class Promoting(_Misbehaving):
        def step_env(self, key: Any, state: Any, action: Any, params: Any) -> Any:
            state, ts = super().step_env(key, state, action, params)
            return state.astype(np.float32), ts

    with pytest.raises(ValueError, match=r"the training loop on Misbehaving does not trace "
                                         r"\(scan body .* pgjax.check_env\(env, params\)"):
        pgjax.train((Promoting(), None), "reinforce", total_steps=64, num_envs=2, num_steps=8)


def test_a_loaded_policy_names_the_shape_it_takes(finished: tuple[pgjax.Result, Path]) -> None:
    policy = pgjax.load_policy(finished[1])
    with pytest.raises(ValueError, match=r"obs of shape \(3,\) is not allowed: this policy "
                                         r"takes one observation \(4,\)"):
        policy(np.zeros(3))
    assert np.shape(policy(np.zeros((5, 4)))) == (5,)


def test_a_registered_name_with_a_slash_gets_a_default_folder() -> None:
    from pgjax.cli import folder_name

    assert folder_name("brax/ant-ppo-seed0") == "brax_ant-ppo-seed0"
    assert folder_name("my/CartPole-v1-ppo-seed0") == "my_CartPole-v1-ppo-seed0"


# --------------------------------------------------------------------------- divergence


@pytest.mark.parametrize("algo, settings", [
    ("spsa", {"step_size": 1e38}),
    ("openai_es", {"learning_rate": 1e30}),
    ("ars_v1", {"step_size": 1e38}),
])
def test_gradient_free_methods_stop_when_they_diverge(tmp_path: Path, algo: str,
                                                      settings: dict[str, float]) -> None:
    run_dir = tmp_path / "run"
    with pytest.raises(NonFiniteError, match="not finite"):
        pgjax.train("CartPole-v1", algo, num_generations=4, out=run_dir, **settings)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "diverged"


def test_a_search_whose_optimiser_state_overflows_is_not_sound() -> None:
    trainer, hparams = pgjax.make_trainer("CartPole-v1", "openai_es", num_generations=2)
    state = trainer.init(jax.random.key(0), hparams).learner_state
    check = trainer.loop.state_finite
    assert bool(check(state))
    leaves, treedef = jax.tree_util.tree_flatten_with_path(state)
    for i, (path, leaf) in enumerate(leaves):
        name, leaf = jax.tree_util.keystr(path), jax.numpy.asarray(leaf)
        if not jax.numpy.issubdtype(leaf.dtype, jax.numpy.floating) or not leaf.size \
                or "hparams" in name:  # (checked settings: they refuse inf themselves)
            continue
        broken = [x for _, x in leaves]
        broken[i] = leaf.at[(0,) * leaf.ndim].set(np.inf)
        sound = bool(check(jax.tree.unflatten(treedef, broken)))
        assert sound == ("fitness" in name.lower() or "values" in name.lower()), name


# --------------------------------------------------------------------------- SIGTERM


def test_sigterm_checkpoints_at_the_chunk_boundary_and_resumes_bitwise(
        finished: tuple[pgjax.Result, Path], tmp_path: Path) -> None:
    cut = tmp_path / "cut"
    flags = ["--algo", "ppo", "--steps", str(PPO["total_steps"]), "--quiet", "--set",
             *(f"{k}={v}" for k, v in PPO.items() if k != "total_steps"), "--out", str(cut)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # A chunk per iteration and a pause after each (a module given to --import), so the
    # signal surely comes mid-run.
    (tmp_path / "slow_chunks.py").write_text(SLOW_CHUNKS)
    proc = subprocess.Popen([sys.executable, "-m", "pgjax.cli", "train", *flags, "--import",
                             "slow_chunks"],
                            env={**env, "PYTHONPATH": os.pathsep.join(
                                [str(tmp_path), env.get("PYTHONPATH", "")])},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err = signal_after_first_chunk(proc, cut, signal.SIGTERM, timeout=600)
    assert proc.returncode == 130, err
    assert "SIGTERM" in err and "--resume" in err
    summary = json.loads((cut / "summary.json").read_text())
    assert summary["status"] == "interrupted" and 1 <= summary["iterations_done"] < 4
    assert checkpoint_steps(cut / "checkpoints")[-1] == summary["iterations_done"]
    pgjax.train(resume=cut)
    assert (cut / "metrics.jsonl").read_bytes() == (finished[1] / "metrics.jsonl").read_bytes()
