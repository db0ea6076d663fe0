"""Run every fuzz target (``fuzz/fuzz_*.py``) and report executions and findings.

    python fuzz/run_all.py --seconds 20 [--jobs 2] [--only sens,pincam]   # explore (make fuzz)
    python fuzz/run_all.py --ci [--jobs 2]                                 # the CI pass (make fuzz-ci)

Each target runs in its own process (so its memory bound is its own); what libFuzzer finds is
written to ``fuzz/crashes/<name>-...``. The exit status is 1 when any target found something.

Exploring (the default) fuzzes each target for ``--seconds`` on its persistent corpus
``fuzz/corpus/<name>/``, seeded from the test fixtures on first use, so it goes further each run.

``--ci`` (what CI runs, and fails on) makes the same inputs in every run of the same code: each
target starts from an empty corpus and the fixtures' seeds plus the inputs of earlier findings
(``tests/data/fuzz/<name>/``), handed to libFuzzer in name order and run before any mutation,
with a fixed ``-seed``, ``PYTHONHASHSEED`` and number of executions (:data:`CI_RUNS`), no
reloading of the corpus, a per-input time bound of :data:`CI_INPUT_SECONDS`, and the runner's
own repeatability fixes (``fuzz/runner.py``: atheris's counters in code order, a fixed process
id). Two such runs report the same executions, coverage and ``trace`` (a digest of every input
libFuzzer kept, with the mutations that made it) per target, whether targets run one or two at a
time and however loaded the machine; what is left to differ between machines is the code itself:
Python and the packages the report's first line names. So a finding in CI is one that
``make fuzz-ci`` makes locally too, at the same execution, given the same versions. The report
gives one line per target and, for each finding, the input's file under ``fuzz/crashes/``; the
exit status is 1 then.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import re
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

FUZZ_DIR = Path(__file__).resolve().parent
CORPUS_DIR = FUZZ_DIR / "corpus"
CRASH_DIR = FUZZ_DIR / "crashes"
FINDINGS_DIR = FUZZ_DIR.parent / "tests" / "data" / "fuzz"
"""Inputs of earlier findings, one folder per target: the regression tests' files, replayed by --ci."""
RSS_LIMIT_MB = 4096
"""libFuzzer's resident-memory bound, a backstop above the address-space bound of runner.py."""
CI_SEED = 24
"""libFuzzer's ``-seed`` in --ci runs."""
CI_RUNS = {"azure_mkv": 4000, "camera_json": 55000, "checkpoint": 16000, "depth_npy": 19000, "depth_png": 12000,
           "depth_tiff": 19000, "folder": 9000, "intrinsics": 44000, "nyuv2_mat": 8000, "pincam": 47000,
           "realsense_bag": 12000, "rosbag": 1500, "rosbag_mcap": 1000, "sens": 19000, "tum_list": 46000}
"""Executions per target in --ci runs: about 20 s of fuzzing each on an idle core, after about 20 s
of imports (measured as CPU time, the 'cpu s' column, on a loaded 2-core machine)."""
CI_INPUT_SECONDS = 10
"""libFuzzer's per-input time bound in --ci runs: five times the exploring one (the runner's
INPUT_SECONDS), since a wall-clock bound cannot repeat exactly and a loaded CI machine must not
turn a slow input into a finding; the slowest input of a --ci run takes well under a second."""
PACKAGES = ("atheris", "pillow", "h5py", "numpy", "scipy", "opencv-python-headless", "opencv-python", "torch", "av",
            "rosbags", "lz4")
"""The distributions whose code decides the inputs (the fuzzer, the instrumented Pillow, the readers'
libraries): the report names their versions, which two runs must share to make the same inputs."""


@dataclass
class Outcome:
    name: str
    executions: int
    seconds: float
    cpu_seconds: float
    """CPU time of the target's process, imports (about 20 s) included: what it takes on an idle core."""
    status: int
    coverage: str
    """libFuzzer's last 'cov: ft: corp:' figures (code edges, features, corpus inputs)."""
    trace: str
    """A digest of libFuzzer's NEW and REDUCE lines (execution, coverage, size and mutations of each
    input it kept, without speed and memory): equal in two runs that made the same inputs."""
    finding: str
    """The first line libFuzzer or Python gave about what was found ('' when nothing)."""
    inputs: list[str]
    """The files the finding's input was written to (under fuzz/crashes/)."""


def versions() -> str:
    """Python's and :data:`PACKAGES`' versions, those installed."""
    installed = []
    for name in PACKAGES:
        try:
            installed.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            continue
    return ", ".join([f"python {sys.version.split()[0]}", *installed])


def targets() -> list[str]:
    return sorted(path.stem.removeprefix("fuzz_") for path in FUZZ_DIR.glob("fuzz_*.py"))


def run_target(name: str, seconds: int, log_dir: Path, ci: bool = False) -> Outcome:
    """Fuzz one target for ``seconds`` (or its :data:`CI_RUNS` with ``ci``); its log goes to ``log_dir/<name>.log``."""
    CRASH_DIR.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"dmzoo-fuzz-ci-{name}-") as fresh:
        corpus = Path(fresh) / "corpus"  # the runner writes the seeds beside it (corpus-seeds/)
        command = [sys.executable, str(FUZZ_DIR / f"fuzz_{name}.py"), str(corpus) if ci else str(CORPUS_DIR / name)]
        env = dict(os.environ)
        if ci:
            command += [str(FINDINGS_DIR / name)] if (FINDINGS_DIR / name).is_dir() else []
            command += [f"-runs={CI_RUNS[name]}", f"-seed={CI_SEED}", "-reload=0", f"-timeout={CI_INPUT_SECONDS}",
                        "-dmzoo_ci=1"]
            env["PYTHONHASHSEED"] = "0"
        else:
            command += [f"-max_total_time={seconds}"]
        command += [f"-rss_limit_mb={RSS_LIMIT_MB}", "-print_final_stats=1", f"-artifact_prefix={CRASH_DIR / name}-"]
        started = time.monotonic()
        with open(log_dir / f"{name}.log", "wb") as log_file:
            process = subprocess.Popen(command, stdout=log_file, stderr=subprocess.STDOUT, env=env)
            _, wait_status, usage = os.wait4(process.pid, 0)  # wait4, not wait: the child's own CPU time
            process.returncode = os.waitstatus_to_exitcode(wait_status)
    log = (log_dir / f"{name}.log").read_text(errors="replace")
    executions = re.findall(r"stat::number_of_executed_units:\s*(\d+)", log) or re.findall(r"#(\d+)\s", log)
    coverage = re.findall(r"cov: (\d+) ft: (\d+) corp: (\d+)", log)
    kept = [re.sub(r" exec/s: \d+ rss: \d+Mb", "", line) for line in log.splitlines()
            if re.match(r"#\d+\s+(NEW|REDUCE) ", line)]
    finding = ""
    if process.returncode != 0:  # a Python finding ends the log with its exception; libFuzzer's say ERROR
        lines = [line.strip() for line in log.splitlines() if line.strip()]
        finding = next((line for line in lines if "ERROR: libFuzzer" in line), lines[-1] if lines else
                       f"exit status {process.returncode}")
    return Outcome(name, int(executions[-1]) if executions else 0, time.monotonic() - started,
                   usage.ru_utime + usage.ru_stime, process.returncode, "/".join(coverage[-1]) if coverage else "-",
                   hashlib.sha1("\n".join(kept).encode()).hexdigest()[:12], finding,
                   list(dict.fromkeys(re.findall(r"(?:input|Test unit) written to (\S+)", log))) if finding else [])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=60, help="fuzzing time per target (default 60)")
    parser.add_argument("--ci", action="store_true",
                        help="the CI pass: fresh corpus, fixed -seed and executions per target (CI_RUNS)")
    parser.add_argument("--jobs", type=int, default=1, help="targets run at once (default 1)")
    parser.add_argument("--only", default="", help="comma-separated target names (default: all)")
    parser.add_argument("--logs", type=Path, default=FUZZ_DIR / "logs", help="folder for each target's log")
    args = parser.parse_args(argv)
    names = [name for name in targets() if not args.only or name in args.only.split(",")]
    if args.ci and (missing := [name for name in names if name not in CI_RUNS]):
        parser.error(f"no CI_RUNS entry for target(s) {', '.join(missing)}: add one to fuzz/run_all.py")
    args.logs.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        outcomes = list(pool.map(lambda name: run_target(name, args.seconds, args.logs, args.ci), names))
    if args.ci:
        print(f"fuzz-ci with {versions()}")
    print(f"{'target':<12} {'executions':>11} {'seconds':>8} {'cpu s':>6}  {'cov/ft/corp':<15} {'trace':<12}  finding")
    for outcome in outcomes:
        result = f"FOUND: {outcome.finding}" if outcome.status else "none"
        print(f"{outcome.name:<12} {outcome.executions:>11} {outcome.seconds:>8.1f} {outcome.cpu_seconds:>6.1f}  "
              f"{outcome.coverage:<15} {outcome.trace:<12}  {result}")
        for path in outcome.inputs:
            print(f"{'':<12} input: {path}")
    found = [outcome.name for outcome in outcomes if outcome.status != 0]
    if found:
        print(f"FINDINGS in {', '.join(found)} (exit status 1): inputs in {CRASH_DIR}/, logs in {args.logs}/; "
              f"replay one with `python fuzz/fuzz_<target>.py fuzz/crashes/<file>`, fix the parser, then add the "
              f"input to tests/data/fuzz/<target>/ with a regression test in tests/test_untrusted_files.py")
    else:
        print(f"no findings in {len(outcomes)} targets")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
