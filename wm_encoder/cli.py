"""The ``wm-encoder`` command: collect maps, train the autoencoder, export the encoder, probe h.

    wm-encoder collect --preset small --out data/small
    wm-encoder collect --preset families-cpu --out data/families
    wm-encoder train --data data/small --out runs/ae-skip --steps 2000
    wm-encoder train --data data/small --out runs/ae-noskip --steps 2000 --no-skip
    wm-encoder export --checkpoint runs/ae-skip/checkpoint.pt --out encoder.pt
    wm-encoder probe --data data/small --model skip=runs/ae-skip/checkpoint.pt \
        --model no-skip=runs/ae-noskip/checkpoint.pt --out reports/latent
    wm-encoder verify --data data/small

Every command is a thin layer over an importable function (`collect`, `train_on_dataset`,
`export_encoder`, `probe_report`, `verify_collection`); see ``wm-encoder COMMAND --help``.
Errors follow the shared contract (`mapf_common.command_line`): one ``wm-encoder: error: ...``
line on stderr and exit status 2, before any work where the input allows it. The torch-based
modules are imported inside the commands, so ``--help`` works without the world-model extra.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

from mapf_common.command_line import Extra, command
from mapf_common.files import check_writable_target
from wm_encoder.config import COLLECT_PRESETS, ModelConfig, TrainConfig

WORLD_MODEL = Extra(
    "world-model", ("torch", "tqdm", "tensorboard", "matplotlib"),
    hint="install the CPU build of torch first: pip install torch --index-url "
         "https://download.pytorch.org/whl/cpu")
"""The ``world-model`` extra (pyproject.toml), named by every command that needs torch."""


def _path(text: str) -> Path:
    """A path option's value; '' is refused (``Path("")`` would be the current folder)."""
    if not text:
        raise argparse.ArgumentTypeError("must name a file or folder, got '' (which would be "
                                         "the current folder)")
    return Path(text)


@command("wm-encoder", extras=(WORLD_MODEL,))
def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``wm-encoder``; returns the exit status."""
    parser = argparse.ArgumentParser(prog="wm-encoder", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    collect = commands.add_parser("collect", help="record global maps of random rollouts")
    collect.add_argument("--preset", choices=sorted(COLLECT_PRESETS), default="small")
    collect.add_argument("--out", required=True, type=_path, help="dataset folder")
    collect.add_argument("--agent-counts", type=int, nargs="+", help="override N values")
    collect.add_argument("--episodes", type=int, help="override episodes per N")
    collect.add_argument("--steps", type=int, help="override steps per episode")
    collect.add_argument("--seed", type=int, help="override the root seed")
    collect.add_argument("--scenarios", nargs="+", metavar="FAMILY",
                         help="override the scenario families (open dense obstacles "
                              "bottleneck rooms); dense is collected at its capacity")
    collect.add_argument("--no-progress", action="store_true")

    train = commands.add_parser("train", help="train the autoencoder on a collected dataset")
    train.add_argument("--data", required=True, type=_path)
    train.add_argument("--out", required=True, type=_path, help="run folder (resumed if present)")
    train.add_argument("--no-skip", action="store_true", help="ablation without skips")
    train.add_argument("--latent-dim", type=int, default=ModelConfig().latent_dim)
    for name in ("steps", "batch_size", "learning_rate", "eval_every", "checkpoint_every",
                 "seed"):
        default = getattr(TrainConfig(), name)
        train.add_argument(f"--{name.replace('_', '-')}", type=type(default), default=default)
    train.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    train.add_argument("--loss", choices=("bce", "mse"), default=TrainConfig().loss,
                       help="training objective (validation is MSE either way)")
    train.add_argument("--no-resume", action="store_true",
                       help="start over, overwriting the run folder, instead of resuming")
    train.add_argument("--no-progress", action="store_true")

    export = commands.add_parser("export", help="write the frozen encoder of a checkpoint")
    export.add_argument("--checkpoint", required=True, type=_path)
    export.add_argument("--out", required=True, type=_path)

    probe = commands.add_parser("probe", help="latent-quality report (h alone, linear probes)")
    probe.add_argument("--data", required=True, type=_path)
    probe.add_argument("--model", required=True, action="append", metavar="LABEL=CHECKPOINT",
                       help="a trained autoencoder; repeat for the skip / no-skip pair")
    probe.add_argument("--out", required=True, type=_path)
    probe.add_argument("--max-train-frames", type=int, default=20_000)
    probe.add_argument("--max-val-frames", type=int, default=5_000)
    probe.add_argument("--decoder-steps", type=int, default=1_000)

    verify = commands.add_parser(
        "verify", help="check every shard of a collection against its manifest's sha256")
    verify.add_argument("--data", required=True, type=_path, help="dataset folder")

    args = parser.parse_args(argv)
    return {"collect": _collect, "train": _train, "export": _export, "probe": _probe,
            "verify": _verify}[args.command](args) or 0


def _log(message: str) -> None:
    print(f"wm-encoder: {message}", file=sys.stderr)


def _collect(args: argparse.Namespace) -> None:
    from wm_encoder.collect import collect

    config = COLLECT_PRESETS[args.preset]
    overrides = {"agent_counts": tuple(args.agent_counts) if args.agent_counts else None,
                 "episodes_per_count": args.episodes, "steps_per_episode": args.steps,
                 "seed": args.seed,
                 "scenarios": tuple(args.scenarios) if args.scenarios else None}
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
    manifest = collect(config, args.out, progress=not args.no_progress, log=_log)
    frames = sum(shard["n_frames"] for shard in manifest["shards"])
    print(f"{args.out}: {frames} maps in {len(manifest['shards'])} shards")


def _train(args: argparse.Namespace) -> None:
    from wm_encoder.training import train_on_dataset

    model_config = ModelConfig(latent_dim=args.latent_dim, skip_connections=not args.no_skip)
    train_config = TrainConfig(
        steps=args.steps, batch_size=args.batch_size, learning_rate=args.learning_rate,
        eval_every=args.eval_every, checkpoint_every=args.checkpoint_every, seed=args.seed,
        device=args.device, loss=args.loss)
    result = train_on_dataset(model_config, train_config, args.data, args.out,
                              resume=not args.no_resume, progress=not args.no_progress)
    print(f"{args.out}: step {result['step']}, validation MSE {result['val_loss']:.6f}")


def _export(args: argparse.Namespace) -> None:
    from wm_encoder.export import export_encoder

    print(export_encoder(args.checkpoint, args.out))


def _probe(args: argparse.Namespace) -> None:
    from wm_encoder.probe import probe_report, report_markdown, write_report

    checkpoints = {}
    for item in args.model:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise ValueError(f"--model expects LABEL=CHECKPOINT, got {item!r}")
        checkpoints[label] = Path(path)
    check_writable_target(args.out, kind="folder")  # before the probes' minutes of work
    report = probe_report(args.data, checkpoints, max_train_frames=args.max_train_frames,
                          max_val_frames=args.max_val_frames, decoder_steps=args.decoder_steps)
    json_path, md_path = write_report(report, args.out)
    print(report_markdown(report))
    print(f"wrote {json_path} and {md_path}")


def _verify(args: argparse.Namespace) -> None:
    from wm_encoder.shards import MANIFEST_NAME, verify_collection

    manifest, faults = verify_collection(args.data)
    shards = manifest["shards"]
    if faults:
        listed = "; ".join(f"{name} ({fault})" for name, fault in faults.items())
        raise ValueError(f"{args.data}: {len(faults)} of {len(shards)} shards do not match "
                         f"{MANIFEST_NAME}: {listed}; rerun the wm-encoder collect command that "
                         "made it to collect them again")
    frames = sum(shard["n_frames"] for shard in shards)
    state = ("complete" if manifest["complete"] else
        "incomplete (rerun the wm-encoder collect command that made it to finish it)")
    print(f"{args.data}: {len(shards)} shards, {frames} maps, every size and sha256 matches "
          f"{MANIFEST_NAME}; the collection is {state}")


if __name__ == "__main__":
    sys.exit(main())
