"""Fuzz every reader of a foreign or own format: each input in its own process, under a memory
and a time limit; every outcome must be success or a `CgisnetError` naming the file.

    .venv/bin/python scripts/fuzz.py --reader all --count 10000 --seed 0 --jobs 1 \
        --out fuzz-report.json
    .venv/bin/python scripts/fuzz.py --list
    .venv/bin/python scripts/fuzz.py --replay sens:123 --seed 0      # one input, in-process

For each reader (scripts/fuzz_readers.py) a valid seed folder is written once with the
project's writers; input i of a reader is the seed with its target file mutated by a generator
seeded with (seed, reader, i) (scripts/fuzz_mutators.py), so `--replay` rebuilds it exactly. The
input is copied into a fresh folder and read by the reader's call in a forked child with
RLIMIT_AS = its size at fork + `--memory-mib` and a wall-clock limit of `--timeout` seconds.

Outcomes: ok · named (a CgisnetError naming the file or its folder) — the two acceptable ones —
and unnamed (a CgisnetError naming no file) · other (any other exception) · memory
(MemoryError) · crash (the child died: a signal or no answer) · timeout · invalid (the read
succeeded but returned what its check refuses, e.g. a NaN pose). The exit status is 1 when any
input was not acceptable. See docs/reliability.md.
"""

from __future__ import annotations

import argparse
import faulthandler
import json
import logging
import os
import random
import re
import resource
import select
import shutil
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

# Forked children must not inherit busy thread pools (OpenMP in torch, faiss, numpy's BLAS):
# set before anything imports numpy.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fuzz_mutators import mutate  # noqa: E402
from fuzz_readers import READERS, Reader  # noqa: E402
from tqdm import tqdm  # noqa: E402

from cgisnet.io.errors import CgisnetError  # noqa: E402

OUTCOMES = ("ok", "named", "unnamed", "other", "memory", "crash", "timeout", "invalid")
ACCEPTABLE = ("ok", "named")
EXAMPLES_PER_GROUP = 3
MESSAGE_CHARS = 300


@dataclass
class Result:
    """What one input got."""

    index: int
    outcome: str
    mutation: str
    message: str = ""
    where: str = ""
    """The innermost frame of cgisnet's code the exception passed through (file:line function)."""
    seconds: float = 0.0
    """The read alone (not the fork), as the child measured it."""


@dataclass
class ReaderReport:
    """The counts and examples of one reader's run."""

    reader: str
    counts: Counter = field(default_factory=Counter)
    groups: dict = field(default_factory=dict)
    """signature → {outcome, where, count, examples: [{index, mutation, message}]}: every
    input that was not acceptable, grouped by outcome, exception type and place."""
    seconds: float = 0.0
    slowest: dict = field(default_factory=dict)
    """{index, seconds, mutation} of the slowest input that answered."""

    def add(self, r: Result) -> None:
        self.counts[r.outcome] += 1
        if r.seconds > self.slowest.get("seconds", -1.0):
            self.slowest = {"index": r.index, "seconds": round(r.seconds, 3),
                            "mutation": r.mutation}  # fmt: skip
        if r.outcome in ACCEPTABLE:
            return
        key = _signature(r)
        group = self.groups.setdefault(
            key, {"outcome": r.outcome, "where": r.where, "count": 0, "examples": []}
        )
        group["count"] += 1
        if len(group["examples"]) < EXAMPLES_PER_GROUP:
            group["examples"].append(
                {"index": r.index, "mutation": r.mutation, "message": r.message}
            )

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @property
    def failures(self) -> int:
        return self.total - sum(self.counts[o] for o in ACCEPTABLE)

    def to_dict(self) -> dict:
        return {"counts": {o: self.counts[o] for o in OUTCOMES}, "inputs": self.total,
                "not_acceptable": self.failures, "seconds": round(self.seconds, 2),
                "slowest": self.slowest,
                "groups": sorted(self.groups.values(), key=lambda g: -g["count"])}  # fmt: skip


def _signature(r: Result) -> str:
    kind = r.message.split(":", 1)[0] if r.outcome in ("other", "memory", "unnamed") else ""
    if r.outcome == "invalid":
        kind = re.sub(r"[-\d.e+]+|'[^']*'", "N", r.message)[:80]
    return f"{r.outcome}|{kind}|{r.where}"


# --------------------------------------------------------------------------- seeds


class Seeds:
    """The seed folders, written once each (readers sharing a seed function share the folder)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._made: dict[str, Path] = {}

    def folder(self, reader: Reader) -> Path:
        key = reader.seed.__name__
        if key not in self._made:
            folder = self.root / key
            folder.mkdir(parents=True)
            reader.seed(folder)
            self._made[key] = folder
        return self._made[key]


def make_input(
    reader: Reader, seed_folder: Path, seed: int, index: int
) -> tuple[bytes | None, str]:
    """The bytes of input `index` of `reader` (None: the file is deleted) and its description."""
    data = (seed_folder / reader.target).read_bytes()
    rng = random.Random(f"{seed}/{reader.name}/{index}")
    try:
        return mutate(data, rng, reader.target_spec(data))
    except Exception as exc:  # a bug of the harness: say which input, for --replay
        raise RuntimeError(f"making input {reader.name}:{index} (seed {seed}) failed") from exc


def write_input(reader: Reader, seed_folder: Path, work: Path, data: bytes | None) -> None:
    shutil.copytree(seed_folder, work, symlinks=True)
    target = work / reader.target
    if data is None:
        target.unlink()
    else:
        target.write_bytes(data)


# --------------------------------------------------------------------------- one input


def classify(reader: Reader, work: Path) -> tuple[str, str, str]:
    """(outcome, message, where) of reading the input in `work` (in this process)."""
    try:
        if reader.fixup is not None:
            reader.fixup(work)
        result = reader.call(work)
        problem = reader.check(result) if reader.check is not None else None
        return ("invalid", problem, "") if problem else ("ok", "", "")
    except CgisnetError as exc:
        message = str(exc)
        named = Path(reader.target).name in message or str(work) in message
        return ("named" if named else "unnamed"), _line(exc, work), _where(exc)
    except MemoryError as exc:
        return "memory", _line(exc, work), _where(exc)
    except BaseException as exc:  # every other exception is what is counted
        return "other", _line(exc, work), _where(exc)


def _line(exc: BaseException, work: Path) -> str:
    """`Type: first line of the message`, the input folder shown as `<input>`."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    text = text.replace(str(work), "<input>")
    line = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return line[:MESSAGE_CHARS]


def _where(exc: BaseException) -> str:
    """The innermost frame in cgisnet's sources (else the innermost frame) of the traceback."""
    frames = traceback.extract_tb(exc.__traceback__)
    ours = [f for f in frames if "/cgisnet/" in f.filename.replace("\\", "/")]
    frame = (ours or frames or [None])[-1]
    if frame is None:
        return ""
    name = frame.filename.replace("\\", "/")
    name = name.split("/src/", 1)[-1] if "/src/" in name else Path(name).name
    return f"{name}:{frame.lineno} {frame.name}"


Task = Callable[[], tuple[str, str, str]]
"""What a child runs: returns (outcome, message, where)."""


def _child(task: Task, write_fd: int, memory_mib: int, timeout: float,
           output: Path | None = None) -> None:  # fmt: skip
    """The forked child: limits, output to `output` (else nowhere), run, answer, exit."""
    code = 0
    faulthandler.disable()  # a crashing input is the parent's to report, not a stack dump
    try:
        _one_thread()
        size = _address_space_bytes()
        limit = size + memory_mib * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        cpu = int(timeout) + 5  # a backstop; the parent's wall clock normally acts first
        resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu))
        sink = os.open(output or os.devnull, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        os.dup2(sink, 1)
        os.dup2(sink, 2)
        if output is None:
            logging.disable(logging.CRITICAL)
        warnings.simplefilter("ignore")
        start = time.perf_counter()
        outcome, message, where = task()
        seconds = time.perf_counter() - start
        payload = json.dumps({"outcome": outcome, "message": message, "where": where,
                              "seconds": seconds})  # fmt: skip
        os.write(write_fd, payload.encode()[:60_000])
    except BaseException:  # the parent reports a child that answers nothing
        code = 3
    finally:
        os._exit(code)


def _one_thread() -> None:
    """One OpenMP thread in the child: a pool the parent started (faiss or torch ran there, e.g.
    in a test session) does not exist after fork, and a child entering a parallel region with
    it waits forever."""
    if "faiss" in sys.modules:
        sys.modules["faiss"].omp_set_num_threads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _fork(task: Task, memory_mib: int, timeout: float, output: Path | None = None):
    """(pid, read end of the answer pipe) of a child running `task`."""
    read_fd, write_fd = os.pipe()
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid == 0:
        os.close(read_fd)
        _child(task, write_fd, memory_mib, timeout, output)
    os.close(write_fd)
    return pid, read_fd


def run_isolated(task: Task, timeout: float = 10.0, memory_mib: int = 2048,
                 output: Path | None = None, mutation: str = "") -> Result:  # fmt: skip
    """`task` in a forked child under the limits (what one fuzz input gets), waited for."""
    pid, fd = _fork(task, memory_mib, timeout, output)
    run = _Running(0, mutation, pid, fd, None, time.monotonic() + timeout)
    while True:
        wait = run.deadline - time.monotonic()
        if wait <= 0:
            return _finish(run, timed_out=True)
        ready, _, _ = select.select([fd], [], [], wait)
        if ready:
            chunk = os.read(fd, 65536)
            if not chunk:
                return _finish(run, timed_out=False)
            run.data += chunk


def _address_space_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


@dataclass
class _Running:
    index: int
    mutation: str
    pid: int
    fd: int
    work: Path | None
    """The input's folder, removed when it is done (None: nothing to remove)."""
    deadline: float
    data: bytes = b""


def _start(reader: Reader, seed_folder: Path, work_root: Path, seed: int, index: int,
           memory_mib: int, timeout: float) -> _Running:  # fmt: skip
    data, mutation = make_input(reader, seed_folder, seed, index)
    work = work_root / f"{reader.name}-{index}"
    write_input(reader, seed_folder, work, data)
    pid, fd = _fork(lambda: classify(reader, work), memory_mib, timeout)
    return _Running(index, mutation, pid, fd, work, time.monotonic() + timeout)


def _finish(run: _Running, timed_out: bool) -> Result:
    if timed_out:
        os.kill(run.pid, signal.SIGKILL)
    _, status = os.waitpid(run.pid, 0)
    os.close(run.fd)
    if run.work is not None:
        shutil.rmtree(run.work, ignore_errors=True)
    if timed_out:
        return Result(run.index, "timeout", run.mutation)
    if run.data:
        answer = json.loads(run.data)
        return Result(run.index, answer["outcome"], run.mutation, answer["message"],
                      answer["where"], answer["seconds"])  # fmt: skip
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        how = signal.Signals(sig).name if sig in signal.Signals._value2member_map_ else sig
        return Result(run.index, "crash", run.mutation, f"killed by signal {how}")
    return Result(run.index, "crash", run.mutation,
                  f"exited with status {os.WEXITSTATUS(status)} without an answer")  # fmt: skip


def run_reader(reader: Reader, seeds: Seeds, work_root: Path, count: int, seed: int = 0,
               jobs: int = 1, timeout: float = 10.0, memory_mib: int = 2048,
               progress: tqdm | None = None, verify_seed: bool = True,
               start: int = 0) -> ReaderReport:  # fmt: skip
    """Fuzz one reader with inputs start..start+count-1, `jobs` children at a time (first
    checking that the unmutated seed reads back, unless `verify_seed` is False)."""
    seed_folder = seeds.folder(reader)
    warm_up()
    if verify_seed:
        check_seed(reader, seed_folder, work_root)
    report = ReaderReport(reader.name)
    began = time.monotonic()
    pending = iter(range(start, start + count))
    running: dict[int, _Running] = {}
    while True:
        while len(running) < max(1, jobs):
            index = next(pending, None)
            if index is None:
                break
            run = _start(reader, seed_folder, work_root, seed, index, memory_mib, timeout)
            running[run.fd] = run
        if not running:
            break
        wait = max(0.0, min(r.deadline for r in running.values()) - time.monotonic())
        ready, _, _ = select.select(list(running), [], [], wait)
        for fd in ready:
            chunk = os.read(fd, 65536)
            if chunk:
                running[fd].data += chunk
                continue
            report.add(_finish(running.pop(fd), timed_out=False))
            if progress is not None:
                progress.update()
        now = time.monotonic()
        for fd in [fd for fd, r in running.items() if r.deadline <= now and fd not in ready]:
            report.add(_finish(running.pop(fd), timed_out=True))
            if progress is not None:
                progress.update()
    report.seconds = time.monotonic() - began
    return report


def warm_up() -> None:
    """Import once, before forking, what a child would otherwise import for every input: Pillow
    loads its ~40 format plugins lazily when an image does not open as the format it claims."""
    from PIL import Image

    Image.init()


def check_seed(reader: Reader, seed_folder: Path, work_root: Path) -> None:
    """The unmutated seed must read back (else every count would be meaningless); also imports
    and warms what the reader needs before the children fork."""
    work = work_root / f"{reader.name}-seed"
    shutil.copytree(seed_folder, work, symlinks=True)
    try:
        outcome, message, where = classify(reader, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if outcome != "ok":
        raise RuntimeError(f"seed of {reader.name} does not read back: {outcome} {message} {where}")


def replay(reader: Reader, seeds: Seeds, work_root: Path, seed: int, index: int) -> None:
    """Input `index` of `reader`, read in this process with its full traceback."""
    seed_folder = seeds.folder(reader)
    data, mutation = make_input(reader, seed_folder, seed, index)
    work = work_root / f"{reader.name}-{index}"
    write_input(reader, seed_folder, work, data)
    print(f"{reader.name}:{index}: {mutation}\ninput folder: {work}")
    if reader.fixup is not None:
        reader.fixup(work)
    result = reader.call(work)
    problem = reader.check(result) if reader.check is not None else None
    print(f"invalid: {problem}" if problem else "ok")


# --------------------------------------------------------------------------- report


def format_table(reports: list[ReaderReport]) -> str:
    head = ["reader", "inputs", *OUTCOMES, "s/input"]
    rows = [head]
    for r in reports:
        per = r.seconds / r.total if r.total else 0.0
        rows.append([r.reader, str(r.total), *(str(r.counts[o]) for o in OUTCOMES), f"{per:.3f}"])
    widths = [max(len(row[k]) for row in rows) for k in range(len(head))]
    lines = [" | ".join(c.rjust(w) if k else c.ljust(w) for k, (c, w) in
                        enumerate(zip(row, widths, strict=True))) for row in rows]  # fmt: skip
    lines.insert(1, "-+-".join("-" * w for w in widths))
    return "\n".join(lines)


def format_groups(reports: list[ReaderReport]) -> str:
    lines = []
    for r in reports:
        for g in sorted(r.groups.values(), key=lambda g: -g["count"]):
            ex = g["examples"][0]
            lines.append(f"{r.reader}: {g['count']} x {g['outcome']} at {g['where'] or '-'}\n"
                         f"    e.g. #{ex['index']} {ex['mutation']}\n    -> {ex['message']}")  # fmt: skip
    return "\n".join(lines)


def markdown_table(doc: dict) -> str:
    """The counts of a `--out` report as the Markdown table of docs/reliability.md."""
    head = ["reader", "inputs", *OUTCOMES, "s/input"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in doc["readers"].items():
        per = r["seconds"] / r["inputs"] if r["inputs"] else 0.0
        cells = [f"`{name}`", str(r["inputs"]), *(str(r["counts"][o]) for o in OUTCOMES)]
        lines.append("| " + " | ".join([*cells, f"{per:.3f}"]) + " |")
    return "\n".join(lines) + "\n"


def summary_line(reports: list[ReaderReport], seconds: float) -> str:
    total = sum(r.total for r in reports)
    counts = Counter()
    for r in reports:
        counts.update(r.counts)
    good = sum(counts[o] for o in ACCEPTABLE)
    bad = ", ".join(f"{o} {counts[o]}" for o in OUTCOMES if o not in ACCEPTABLE and counts[o])
    return (f"fuzz: {total} inputs over {len(reports)} readers in {seconds:.0f} s: {good} "
            f"acceptable (ok {counts['ok']}, named {counts['named']}), {total - good} not"
            + (f" ({bad})" if bad else ""))  # fmt: skip


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reader", default="all", help="a reader name, a comma list, or all")
    p.add_argument("--count", type=int, default=100, help="inputs per reader")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=1, help="children at a time")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds per input")
    p.add_argument("--memory-mib", type=int, default=2048, help="address space per input")
    p.add_argument("--out", type=Path, help="write the JSON report here")
    p.add_argument("--replay", metavar="READER:INDEX", help="run one input in-process")
    p.add_argument("--list", action="store_true", help="list the readers and exit")
    p.add_argument("--table", type=Path, metavar="REPORT",
                   help="print the counts of a --out report as a Markdown table and exit")  # fmt: skip
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.table:
        print(markdown_table(json.loads(args.table.read_text())), end="")
        return 0
    if args.list:
        for r in READERS.values():
            print(f"{r.name:18} {r.what}  [{r.owner}]")
        return 0
    with tempfile.TemporaryDirectory(prefix="cgisnet-fuzz-") as tmp:
        seeds, work_root = Seeds(Path(tmp) / "seeds"), Path(tmp) / "inputs"
        work_root.mkdir()
        if args.replay:
            name, index = args.replay.rsplit(":", 1)
            replay(READERS[name], seeds, work_root, args.seed, int(index))
            return 0
        names = list(READERS) if args.reader == "all" else args.reader.split(",")
        unknown = [n for n in names if n not in READERS]
        if unknown:
            print(f"unknown reader(s) {unknown}; --list shows them", file=sys.stderr)
            return 2
        logging.disable(logging.WARNING)  # the seeds' and readers' warnings, not the table
        start = time.monotonic()
        reports = []
        with tqdm(total=args.count * len(names), unit="input", dynamic_ncols=True) as bar:
            for name in names:
                bar.set_description(name)
                reports.append(run_reader(READERS[name], seeds, work_root, args.count,
                                          args.seed, args.jobs, args.timeout, args.memory_mib,
                                          bar))  # fmt: skip
                if args.out:  # after every reader: a long run stopped half-way keeps its counts
                    write_report(args, reports, time.monotonic() - start)
        seconds = time.monotonic() - start
    print(format_table(reports))
    groups = format_groups(reports)
    if groups:
        print("\nnot acceptable:\n" + groups)
    line = summary_line(reports, seconds)
    print(line)
    if args.out:
        write_report(args, reports, seconds)
    return 1 if any(r.failures for r in reports) else 0


def write_report(args: argparse.Namespace, reports: list[ReaderReport], seconds: float) -> None:
    doc = {"command": " ".join(sys.argv), "count": args.count, "seed": args.seed,
           "jobs": args.jobs, "timeout_s": args.timeout, "memory_mib": args.memory_mib,
           "seconds": round(seconds, 1), "summary": summary_line(reports, seconds),
           "readers": {r.reader: r.to_dict() for r in reports}}  # fmt: skip
    args.out.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
