"""`sgnav`: every command that is not the robot-side runtime.

Subcommands are dispatched lazily so that `sgnav bench bridge` or
`sgnav sim` never pay for importing torch, and the robot-side ones run on a
bare install. Each target is a `main(argv) -> int` function.
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> "module:function"
COMMANDS: dict[str, str] = {
    "data": "training.data.cli:main",
    "eval": "training.eval_cli:main",
    "groups": "training.groups.cli:main",
    "train": "training.train_cli:main",
    "ceiling": "training.studies.eth_ceiling:main",
    "quantize": "quantize.cli:main",
    "sim": "sim.cli:main",
}

# `sgnav bench TOPIC` -> "module:function"
BENCHES: dict[str, str] = {
    "bridge": "firmware_bridge.bench:main",
    "gvo": "training.studies.bench_gvo:main",
    "predictors": "training.studies.bench_predictors:main",
    "runtime": "quantize.bench_runtime:main",
    "budget": "sim.suites.bench_budget:main",
    "fuzz": "training.studies.bench_fuzz:main",
}

USAGE = """usage: sgnav COMMAND [options]

commands:
  data       show what data the project ships and check it loads
  eval       ADE/FDE of named predictors on the leave-one-out splits
  groups     score the trajectory group detector (leave-one-scene-out)
  train      train a learned predictor or the detector
  ceiling    how far below constant velocity eth allows (in-domain training, linear oracle)
  quantize   float checkpoint -> int8 edge model file (and ONNX)
  sim        MuJoCo hardware-in-the-loop scenarios, suites and benches
  bench      benchmarks: {benches}

`sgnav COMMAND --help` shows the options of one command.
"""


def _resolve(target: str):
    module_name, func_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or "?"
        if missing.split(".")[0] in {"torch", "mujoco", "onnxruntime", "onnx", "matplotlib", "tqdm"}:
            raise SystemExit(
                f"sgnav: this command needs '{missing}', which is not installed. "
                "Install the extras: pip install -e '.[train,sim,dev]' (or run `make setup`)."
            ) from exc
        if module_name.startswith(missing) or missing.startswith(module_name.split(".")[0]):
            raise SystemExit(f"sgnav: command module '{module_name}' is not available in this build") from exc
        raise
    return getattr(module, func_name)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = USAGE.format(benches=", ".join(BENCHES))
    if not argv or argv[0] in {"-h", "--help", "help"}:
        print(usage)
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "bench":
        if not rest or rest[0] in {"-h", "--help"}:
            print("usage: sgnav bench TOPIC [options]\n\ntopics: " + ", ".join(BENCHES))
            return 0 if rest else 2
        topic = rest[0]
        if topic not in BENCHES:
            print(f"sgnav bench: unknown topic '{topic}'; choose one of: {', '.join(BENCHES)}", file=sys.stderr)
            return 2
        return int(_resolve(BENCHES[topic])(rest[1:]) or 0)
    if cmd not in COMMANDS:
        print(f"sgnav: unknown command '{cmd}'\n\n{usage}", file=sys.stderr)
        return 2
    return int(_resolve(COMMANDS[cmd])(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
