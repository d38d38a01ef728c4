"""Why does wm-local learn slower? Train the variants that separate its inputs, one seed each.

    python examples/wm_local_ablation.py --steps 1000000 --out runs/wm-local-ablation \
        --encoder experiments/families/world_model/encoder_skip.pt

Trains, with the ``recommended`` preset on 20 robots of the ``open`` family (the `families`
budget's setting) and seed 0: IPPO; IPPO that also observes its own position
(``observe_position``, wm-local's extra local input); WM-MAPPO (h); wm-local (position, f, h)
with the encoder in bfloat16 where native and in float32; and the learned projections
(``PPOConfig.f_projection`` / ``h_projection``): wm-local with f projected to 8 values, with f
and h projected, with h projected, and WM-MAPPO with h projected. Then prints the last
training rollout's agent success, collision-free agent success, steps in collision per robot
and the critic's explained variance of each (from the runs' diagnostics.csv), so each input's
effect on learning is one row.
Finished runs are not retrained (their folders are resumed).
"""

import argparse
import csv
from pathlib import Path

from sb3_ext.config import preset_config
from sb3_ext.training import train

VARIANTS = {  # name: (algo, env options beyond the family, encoder precision, PPOConfig fields)
    "ippo": ("ippo", {}, None, {}),
    "ippo + position": ("ippo", {"observe_position": True}, None, {}),
    "wm-mappo": ("wm-mappo", {}, "auto", {}),
    "wm-mappo (h projected to 8)": ("wm-mappo", {}, "auto", {"h_projection": 8}),
    "wm-local": ("wm-local", {}, "auto", {}),
    "wm-local (float32 encoder)": ("wm-local", {}, "float32", {}),
    "wm-local (f projected to 8)": ("wm-local", {}, "auto", {"f_projection": 8}),
    "wm-local (h projected to 8)": ("wm-local", {}, "auto", {"h_projection": 8}),
    "wm-local (f and h projected to 8)": ("wm-local", {}, "auto",
                                          {"f_projection": 8, "h_projection": 8}),
}
COLUMNS = ("mapf/agent_success", "mapf/agent_success_collision_free",
           "mapf/collisions_per_agent", "train/explained_variance")


def main(argv: list[str] | None = None) -> list[dict]:
    """Train the chosen variants (resuming finished ones) and print their last rollout."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encoder", required=True, help="frozen-encoder file (wm-encoder export)")
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--agents", type=int, default=20)
    parser.add_argument("--family", default="open")
    parser.add_argument("--out", default="runs/wm-local-ablation")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args(argv)
    results = []
    for name in args.variants:
        algo, options, precision, fields = VARIANTS[name]
        config = preset_config(
            "recommended", algo=algo, n_agents=args.agents, total_steps=args.steps, seed=0,
            env_options={"scenario": args.family, **options},
            encoder_path=args.encoder if precision else None,
            **({"encoder_precision": precision} if precision else {}), **fields)
        run = Path(args.out) / name.replace(" ", "_").replace("(", "").replace(")", "")
        train(config, run, progress_bar=False)
        with open(run / "diagnostics.csv", newline="") as handle:
            last = list(csv.DictReader(handle))[-1]
        results.append({"variant": name, **{column: float(last[column]) for column in COLUMNS}})
    print("| variant | " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * (len(COLUMNS) + 1))
    for row in results:
        print(f"| {row['variant']} | " + " | ".join(f"{row[c]:.3f}" for c in COLUMNS) + " |")
    return results


if __name__ == "__main__":
    main()
