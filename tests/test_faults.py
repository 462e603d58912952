"""Fault injection: a crash between every two writes of a run, damaged run files, two writers, a full disk.

A crash is placed right after the k-th durable write of a run (``WORLDEVOLVER_CRASH_AT``, in
``raise`` mode in-process, ``kill`` / ``torn`` in a child process), for every k of a clean run;
the same command then resumes, and its records and final memories must equal the clean run's:
nothing lost, nothing duplicated, no memory ahead of its records. Damaged files must stop a
resume with a one-line error naming the file (exit code 2). Providers: ``test_faults_providers.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from crash_injector import CRASH_AT_ENV, CRASH_MODE_ENV, SimulatedCrash, install, traced_writes
from fake_provider import install_fake_provider
from test_planning_loop import FakeEnv

from worldevolver.cli import main
from worldevolver.evals.plan.config import PlanConfig
from worldevolver.evals.plan.run import PlanRun
from worldevolver.evals.predict.config import PredictConfig
from worldevolver.evals.predict.run import PredictRun
from worldevolver.evals.runs.folder import RunDir
from worldevolver.memory import store
from worldevolver.programs.agents import ExpertPolicy
from worldevolver.programs.methods import build_world_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _faults_lib import canonical, outputs  # noqa: E402, F401  (the campaign's comparison, shared)

install()
DATA = Path(__file__).parent / "fixtures" / "alfworld_small.json"
ARGS = ["predict", "--data", str(DATA), "--env", "alfworld", "--method", "retrieval-copy", "--embedder", "none",
        "--no-progress"]


def predict_config(out: Path, **kw) -> PredictConfig:
    options = {"method": "retrieval-copy", **kw}
    return PredictConfig(data=str(DATA), env="alfworld", out=str(out), embedder="none", progress=False, **options)


class Task:
    def __init__(self, id):
        self.id, self.task_type, self.difficulty, self.subgoals = id, "pick", "easy", []


def plan_run(out: Path) -> PlanRun:
    config = PlanConfig(env="alfworld", agent="expert", expert_p=0.4, world_model="retrieval-copy", out=str(out),
                        trials=2, max_steps=4, progress=False, bootstrap_resamples=50)
    return PlanRun(config, env=FakeEnv(), agent=ExpertPolicy(p=0.4), tasks=[Task("t1"), Task("t2")],
                   world_model=build_world_model("retrieval-copy", None))


RUNS = {
    "predict-retrieval-copy": lambda out: PredictRun(predict_config(out)),
    "predict-worldevolver": lambda out: PredictRun(predict_config(out, method="worldevolver", model="fake/model",
                                                                  preset="fast", layout="completion", limit=14)),
    "predict-reset": lambda out: PredictRun(predict_config(out, reset="trajectory")),
    "plan-expert": plan_run,
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_crash_after_any_write_resumes_to_the_clean_result(name, tmp_path, monkeypatch):
    install_fake_provider(reply=lambda messages: " You arrive at loc 1.")
    make = RUNS[name]
    with traced_writes() as trace:
        make(tmp_path / "clean").run().model_dump()
    clean = outputs(tmp_path / "clean")
    assert {"episodic.json"} <= set(clean) and any(label.startswith("state") for label in trace)
    monkeypatch.setenv(CRASH_MODE_ENV, "raise")
    for k in range(1, len(trace) + 1):
        out = tmp_path / f"crash{k}"
        monkeypatch.setenv(CRASH_AT_ENV, str(k))
        store.reset_write_count()
        with pytest.raises(SimulatedCrash):
            make(out).run().model_dump()
        monkeypatch.delenv(CRASH_AT_ENV)
        make(out).run().model_dump()
        assert outputs(out) == clean, f"crash after write {k} ({trace[k - 1]})"


def _child(out: Path, k: int, mode: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{CRASH_AT_ENV: str(k), CRASH_MODE_ENV: mode})
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import crash_injector; "
            f"crash_injector.install(); from worldevolver.cli import main; main({[*ARGS, '--out', str(out)]!r})")
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)


def test_a_real_kill_and_torn_appends_resume_to_the_clean_result(tmp_path, monkeypatch):
    with traced_writes() as trace:
        assert main([*ARGS, "--out", str(tmp_path / "clean")]) == 0
    clean = outputs(tmp_path / "clean")
    record = trace.index("transitions.jsonl") + 5  # a line inside the first trajectory
    log = [i for i, label in enumerate(trace, start=1) if label == "episodic.jsonl"][1]  # the second log append
    state = [i for i, label in enumerate(trace, start=1) if label == "state.json"][2]
    for k, mode in ((record, "torn"), (log, "torn"), (state, "kill")):
        out = tmp_path / f"{mode}{k}"
        child = _child(out, k, mode)
        assert child.returncode == -9, child.stderr[-2000:]
        assert main([*ARGS, "--out", str(out)]) == 0
        assert outputs(out) == clean, (k, mode, trace[k - 1])


def _one_line_error(capsys, *parts: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(("error: ", "stopped: ")) and "Traceback" not in err, err
    for part in parts:
        assert part in err, (part, err)
    return err


def _partial_run(out: Path, capsys) -> None:
    """A run killed after its second checkpoint (its files are then damaged by the test)."""
    os.environ[CRASH_MODE_ENV] = "raise"
    with traced_writes() as trace:
        assert main([*ARGS, "--out", str(out)]) == 0
    states = [i for i, label in enumerate(trace, start=1) if label == "state.json"]
    for name in ("transitions.jsonl", "state.json", "summary.json", "episodic.json"):
        (out / name).unlink(missing_ok=True)
    import shutil

    shutil.rmtree(out / "checkpoint")
    os.environ[CRASH_AT_ENV] = str(states[2] + 1)  # the first record after checkpoint 2
    store.reset_write_count()
    try:
        with pytest.raises(SimulatedCrash):
            main([*ARGS, "--out", str(out)])
    finally:
        del os.environ[CRASH_AT_ENV], os.environ[CRASH_MODE_ENV]
    capsys.readouterr()


def _flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= 0x01
    path.write_bytes(bytes(data))


DAMAGE = {
    "state-garbage": (lambda o: (o / "state.json").write_text("{garbage"), "state.json is not JSON"),
    "state-empty": (lambda o: (o / "state.json").write_text(""), "state.json is empty"),
    "state-list": (lambda o: (o / "state.json").write_text("[]"), "state.json holds a JSON list"),
    "state-gone": (lambda o: (o / "state.json").unlink(), "but no state.json"),
    "records-truncated": (lambda o: (o / "transitions.jsonl").write_bytes((o / "transitions.jsonl").read_bytes()[:900]),
                          "transitions.jsonl is shorter than its checkpoint"),
    "records-middle": (lambda o: _flip(o / "transitions.jsonl", 300), "transitions.jsonl does not match"),
    "memory-changed": (lambda o: _flip(o / "checkpoint" / "g000002" / "episodic.json", 80),
                       "g000002/episodic.json does not match"),
    "memory-gone": (lambda o: (o / "checkpoint" / "g000002" / "episodic.json").unlink(), "episodic.json is gone"),
    "memory-not-utf8": (lambda o: (o / "checkpoint" / "g000002" / "episodic.json").write_bytes(b"\xff\xfe"),
                        "episodic.json does not match"),
    "log-middle": (lambda o: _flip(o / "checkpoint" / "episodic.jsonl", 200), "episodic.jsonl does not match"),
    "log-truncated": (lambda o: (o / "checkpoint" / "episodic.jsonl").write_bytes(b""), "episodic.jsonl is shorter"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_run_files_stop_the_resume_in_one_line(damage, tmp_path, capsys):
    out = tmp_path / "run"
    _partial_run(out, capsys)
    harm, message = DAMAGE[damage]
    harm(out)
    assert main([*ARGS, "--out", str(out)]) == 2
    _one_line_error(capsys, message)


def test_an_uncommitted_tail_is_cut_and_the_run_completes(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*ARGS, "--out", str(tmp_path / "clean")]) == 0
    _partial_run(out, capsys)
    with (out / "transitions.jsonl").open("ab") as handle:
        handle.write(b'{"index": 99, "garbage')
    with (out / "checkpoint" / "episodic.jsonl").open("ab") as handle:
        handle.write(b"\x00\x00 not a transition\n")
    assert main([*ARGS, "--out", str(out)]) == 0
    assert outputs(out) == outputs(tmp_path / "clean")


def test_two_writers_and_changed_options(tmp_path, capsys):
    out = tmp_path / "run"
    with RunDir(out).lock():
        assert main([*ARGS, "--out", str(out)]) == 2
        _one_line_error(capsys, "is in use: process", "holds its lock")
    assert main([*ARGS, "--out", str(out), "--limit", "5"]) == 0
    capsys.readouterr()
    assert main([*ARGS, "--out", str(out), "--k-episodic", "3"]) == 2
    _one_line_error(capsys, "holds a run with other options (k_episodic: 1 -> 3)", "--force-new")  # ALFWorld fast
    assert main([*ARGS, "--out", str(out), "--k-episodic", "3", "--force-new"]) == 0


@pytest.mark.parametrize("case, message", [
    ("memory-missing", "--memory"), ("out-file", "is a file, not a folder"), ("cache-file", "--cache-dir"),
    ("data-empty", "holds no records"), ("data-malformed", "is well-formed"), ("data-duplicate", "is used by records"),
    ("memory-not-utf8", "episodic.json is not UTF-8 text"),
    ("memory-list", "episodic.json is not a worldevolver memory"),
])
def test_bad_options_and_data_are_one_line_errors(case, message, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "mem").mkdir()
    (tmp_path / "mem" / "episodic.json").write_bytes(b"\xff\xfe" if case == "memory-not-utf8" else b"[1, 2]")
    data = tmp_path / "data.json"
    records = json.loads(DATA.read_text())
    content = {"data-empty": [], "data-malformed": [{"id": 1}], "data-duplicate": records + records[:1]}
    data.write_text(json.dumps(content.get(case, records)))
    extra = {"memory-missing": ["--memory", str(tmp_path / "nowhere")], "out-file": [],
             "cache-file": ["--cache-mode", "record", "--cache-dir", str(tmp_path / "file")],
             "memory-not-utf8": ["--memory", str(tmp_path / "mem")], "memory-list": ["--memory", str(tmp_path / "mem")],
             }.get(case, [])
    out = tmp_path / "file" if case == "out-file" else tmp_path / "run"
    args = [*ARGS, "--out", str(out), *extra]
    args[args.index("--data") + 1] = str(data)
    assert main(args) == 2
    _one_line_error(capsys, message)


def test_a_full_disk_is_a_one_line_error_and_the_run_resumes(tmp_path, capsys, monkeypatch):
    assert main([*ARGS, "--out", str(tmp_path / "clean")]) == 0
    real, calls = os.fsync, [0]

    def fsync(fd):
        calls[0] += 1
        if calls[0] > 12:
            raise OSError(28, "No space left on device")
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    assert main([*ARGS, "--out", str(tmp_path / "run")]) == 2
    _one_line_error(capsys, "No space left on device", "the disk is full")
    monkeypatch.setattr(os, "fsync", real)
    assert main([*ARGS, "--out", str(tmp_path / "run")]) == 0
    assert outputs(tmp_path / "run") == outputs(tmp_path / "clean")


def test_memory_inspect_validates_and_strips_control_characters(tmp_path, capsys):
    from worldevolver.memory.semantic import Mismatch, RuleProposal, SemanticMemory

    hostile = RuleProposal(key="open.x", text="\x1b[31mred\x1b[0m \u202erule")
    memory = SemanticMemory(critic=lambda env, batch: [hostile])

    memory.add_mismatch(Mismatch(state="s", action="a", prediction="p", gold_next="g"))
    memory.save(tmp_path / "semantic.json")
    assert main(["memory", "inspect", str(tmp_path / "semantic.json")]) == 0
    text = capsys.readouterr().out
    assert "red" in text and "\x1b" not in text and "\u202e" not in text and "\\x1b" in text
    for content in (b"\xff\xfe", b"[1, 2]", b'{"format": "worldevolver.semantic", "payload": {"rules": 3}}'):
        (tmp_path / "bad.json").write_bytes(content)
        assert main(["memory", "inspect", str(tmp_path / "bad.json")]) == 2
        _one_line_error(capsys, "bad.json")


def test_a_closed_stdout_ends_quietly(tmp_path):
    child = subprocess.Popen([sys.executable, "-m", "worldevolver.cli", "predict", "--list-methods"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    child.stdout.close()  # like `| head -0`: the reader is gone before the first line
    _, err = child.communicate(timeout=120)
    assert child.returncode == 0 and b"Traceback" not in err and b"BrokenPipe" not in err, err


@pytest.mark.parametrize("form", ["folder", "file"])
def test_a_bad_memory_file_names_the_input_and_a_remedy_that_works(form, tmp_path, capsys):
    (tmp_path / "mem").mkdir()
    (tmp_path / "mem" / "episodic.json").write_bytes(b"[1, 2]")
    given = tmp_path / "mem" if form == "folder" else tmp_path / "mem" / "episodic.json"
    out = tmp_path / "run"
    assert main([*ARGS, "--out", str(out), "--memory", str(given)]) == 2
    err = _one_line_error(capsys, f"--memory {given}: ", "episodic.json is not a worldevolver memory file",
                          "leave --memory out", "--force-new")
    assert "start over with" not in err
    assert main([*ARGS, "--out", str(out), "--force-new"]) == 0  # the remedy it names: it works
