"""The `lapdrake` console script: one subcommand per application in `apps/` (lapdrake.apps).

Each application module defines `add_arguments(parser)` and `run(args) -> int` and stays a thin layer
over library functions that tests call directly. A bad scenario (lapdrake.scenario.ScenarioError, which
names the key) ends any subcommand here, the same way: its message on stderr, exit status 2.

Exit status, the same for every subcommand:

- 0: the work ran and produced what was asked (`gates`: and every gate passed).
- 1: the work ran but failed or produced nothing: no episode replayed or found, an evaluation seed or a
  sweep cell failed, a gate failed, an output could not be written after the work, or a lapdrake bug
  ("internal error", with `--debug` for the traceback).
- 2: usage or input error, found before or while reading the input: a bad argument, a file or folder
  that is missing or is not what the argument names, a scenario, latency table, study, config or
  checkpoint that does not load or is out of range, an output path that cannot be written. One line on
  stderr names the argument, file or key and what was expected.
- 130: interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand name -> (module in lapdrake.apps, one-line help).
SUBCOMMANDS = {
    "simulate": ("simulate", "run simulated appendectomy episodes (scripted surgeon or a policy)"),
    "diagram": ("diagram", "render the diagram a scenario builds (Graphviz SVG)"),
    "identify": ("identify", "identify per-channel logger latency with the swept-sine protocol"),
    "demos": ("demos", "generate a synthetic demonstration corpus in a released layout"),
    "corpus": ("corpus", "inventory and quality check of a corpus before training (corpus check DIR)"),
    "replay": ("replay", "replay recorded episodes through the latency compensator"),
    "export": ("export", "training pairs as a LeRobotDataset v3.0 (export --format lerobot PAIRS --out DATASET)"),
    "train": ("train", "train the diffusion policy"),
    "train-phase": ("train_phase", "train the causal TCN phase predictor"),
    "gates": ("gates", "event-level acceptance gates of a checkpoint on held-out episodes"),
    "evaluate": ("evaluate", "the paper's closed-loop protocol: seeded episodes on Ray, counts with Wilson intervals"),
    "sweep": ("sweep", "a study of configurations (train or reuse, evaluate) on Ray, as the paper's Table 2"),
    "hardware": ("hardware", "the hardware diagram: FR3s over LCM, BLE loggers, endoscope, console keys"),
    "sim-driver": ("sim_driver", "the simulated rig on the hardware diagram's wire (FR3 drivers, jaws, loggers, endoscope), scored"),
}


def _available():
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            yield name, importlib.import_module(f"lapdrake.apps.{module}"), help_text
        except ModuleNotFoundError as e:
            if e.name != f"lapdrake.apps.{module}":
                raise


# Arguments that name a file or folder an application writes (every app uses these names).
OUTPUT_ARGUMENTS = ("out", "summary", "placement", "record", "json", "csv", "plot", "report", "export", "profile_json")
# Of those, the ones that always name a file (`--out` and `--export` are a folder or a file by command).
FILE_ARGUMENTS = ("summary", "placement", "record", "json", "csv", "plot", "report", "profile_json")


def output_problem(path, is_file: bool = False) -> str | None:
    """Why `path` cannot be written (None when it can): its nearest existing ancestor must be a folder
    that this user can create entries in, and a file output must not be an existing folder. Creates
    nothing: `main` creates the missing folders just before the run and removes them again when the run
    is refused or fails, so no empty folder is left behind."""
    import os
    import pathlib
    target = pathlib.Path(path).absolute()
    if is_file and target.is_dir():
        return f"{target} is a folder, not a file"
    if target.is_dir() and not os.access(target, os.W_OK | os.X_OK):
        return f"{target} is not writable"  # a folder argument (--out DIR, --export OUT) written into
    for ancestor in target.parents:
        if ancestor.exists():
            if not ancestor.is_dir():
                return f"{ancestor} is a file, not a folder"
            return None if os.access(ancestor, os.W_OK | os.X_OK) else f"{ancestor} is not writable"
    return None


def _input_errors() -> tuple:
    """Exceptions that mean the user's input was wrong (exit 2 with one line), not a lapdrake bug."""
    from lapdrake.corpus.episode import CorpusError
    from lapdrake.latency import LatencyTableError
    from lapdrake.scenario import ScenarioError
    return (ScenarioError, CorpusError, LatencyTableError, FileNotFoundError, IsADirectoryError,
            NotADirectoryError, PermissionError, FileExistsError, ValueError)


# Commands that simulate: their OpenMP pool (Drake's FEM) gets one thread unless OMP_NUM_THREADS says
# otherwise. On a 2-core machine shared with other work, a second thread only spins against the
# Python systems: a 4 s episode took 6.5–7.5 s wall with one thread and 7.2–9.4 s with two (load ~10).
# Training keeps torch's own default; the evaluation's Ray tasks set one thread themselves.
_SIMULATION_COMMANDS = ("simulate", "demos", "evaluate", "identify", "sim-driver", "hardware")


def _one_openmp_thread_for_simulation(argv) -> None:
    import os
    command = next((a for a in argv if not a.startswith("-")), None)
    if command in _SIMULATION_COMMANDS:
        os.environ.setdefault("OMP_NUM_THREADS", "1")  # before pydrake loads libgomp


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors in one line, as every other input error (subparsers inherit it)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def main(argv=None) -> int:
    import os
    _one_openmp_thread_for_simulation(sys.argv[1:] if argv is None else argv)
    # OpenCV's own warnings (a clip it cannot open) would be a second, unexplained stderr line: the
    # readers report the file and the reason themselves.
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    parser = _Parser(prog="lapdrake", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module, help_text in _available():
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # a usage error (one line, _Parser.error) or --help: its status, for callers of main
        return e.code if isinstance(e.code, int) else 0
    outputs = [getattr(args, dest, None) for dest in OUTPUT_ARGUMENTS]
    for dest, path in zip(OUTPUT_ARGUMENTS, outputs):  # found now, not after the work has run and its results are lost
        problem = path is not None and output_problem(path, is_file=dest in FILE_ARGUMENTS)
        if problem:
            print(f"lapdrake {args.command}: cannot write --{dest.replace('_', '-')} {path}: {problem}", file=sys.stderr)
            return 2
    try:
        created = _create_output_folders(path for path in outputs if path is not None)
    except OSError as e:
        print(f"lapdrake {args.command}: cannot create the output folder {e.filename}: {e.strerror or e}",
              file=sys.stderr)
        return 2
    status = 1
    try:
        status = _run_reporting_errors(args)
        return status
    finally:
        if status != 0:  # a refused or failed run leaves no empty folder behind
            _remove_empty(created)
        if argv is None:
            # The process ends now (the console script, `python -m lapdrake.cli`; a caller passing argv
            # keeps its collector): every output is written and closed, so spare the interpreter's
            # teardown a collection of the millions of pydrake/torch objects (2.2 s -> 0.3 s after a
            # hardware run here) — what keeps `lapdrake hardware`'s exit on a lost rig within its bound.
            import gc
            gc.freeze()


def _create_output_folders(paths) -> list:
    """Creates the missing folders the outputs go into; returns those created, deepest first."""
    import pathlib
    created = []
    for path in paths:
        missing = [p for p in pathlib.Path(path).absolute().parents if not p.exists()]
        for folder in reversed(missing):
            folder.mkdir()
            created.append(folder)
    return created[::-1]


def _remove_empty(folders) -> None:
    for folder in folders:
        try:
            folder.rmdir()
        except OSError:  # the run wrote something there after all
            pass


def _one_line(error: Exception) -> str:
    """An exception's message on one line (some libraries' messages run over several)."""
    return " ".join(line.strip() for line in str(error).splitlines() if line.strip())


def _run_reporting_errors(args) -> int:
    """The subcommand's exit status; bad input is one line naming what was wrong, never a traceback,
    unless --debug asks for it."""
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        if args.debug:
            raise
        print(f"lapdrake {args.command}: interrupted", file=sys.stderr)
        return 130
    except _input_errors() as e:
        if args.debug:
            raise
        print(f"lapdrake {args.command}: {_one_line(e)}", file=sys.stderr)
        return 2
    except Exception as e:  # a lapdrake bug: still one line, with the way to the traceback
        if args.debug:
            raise
        print(f"lapdrake {args.command}: internal error {type(e).__name__}: {_one_line(e)} (run with --debug "
              "for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
