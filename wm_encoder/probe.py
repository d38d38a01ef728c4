"""Latent-quality evidence: does h carry the scene, or do the skip connections?

With skip connections the decoder can rebuild a map from the skip tensors alone, so a low
reconstruction error says nothing about h, the only thing the policy sees. For each trained
autoencoder this module measures, on validation episodes the autoencoder never trained on:

1. ``recon_mse``: plain reconstruction error (skips in use, as trained);
2. ``h_only_mse``: reconstruction with every skip tensor zeroed, i.e. from h alone (for a
   model without skips this equals ``recon_mse``);
   ``h_decoder_mse``: a fresh decoder without skips trained on the frozen h, the fairer
   "how much of the image is in h" (the zero-skip decoder is out of its training
   distribution);
3. held-out linear probes (ridge regression on standardized h, fitted on training frames,
   scored on validation frames) to ground truth recorded during collection: the number of
   robots, the coarse occupancy grid (robots per cell) and the mean distance to goal, as R².

A randomly initialised encoder of the same architecture is reported as a reference: a probe
score is only evidence where it beats what random features of the same size already give.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mapf_env.files import write_atomic
from wm_encoder.checkpoints import load_checkpoint
from wm_encoder.config import ModelConfig
from wm_encoder.dataset import MapDataset, MapSubset
from wm_encoder.model import MapAutoencoder, MapDecoder, maps_to_tensor

TARGETS = ("n_agents", "occupancy", "mean_goal_distance")
_RIDGE_ALPHAS = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)


def probe_report(data_root: str | Path, checkpoints: dict[str, str | Path], *,
                 max_train_frames: int = 20_000, max_val_frames: int = 5_000,
                 decoder_steps: int = 1_000, batch_size: int = 64, seed: int = 0,
                 include_random_baseline: bool = True) -> dict[str, Any]:
    """Measure every autoencoder in `checkpoints` (label → training checkpoint) on one dataset.

    The train/validation split is the one each checkpoint was trained with (its
    ``split_seed`` and ``val_fraction``), so validation frames are unseen by the autoencoder.
    Returns a JSON-ready dict: per label the three reconstruction errors and the probe R².
    """
    dataset = MapDataset(data_root)
    results: dict[str, Any] = {}
    models: list[tuple[str, MapAutoencoder, dict]] = []
    for label, path in checkpoints.items():
        checkpoint = load_checkpoint(path)
        config = ModelConfig.from_dict(checkpoint["model_config"])
        if config.map_size != dataset.map_size:
            raise ValueError(f"{path}: trained on {config.map_size}px maps, dataset "
                             f"{data_root} has {dataset.map_size}px maps")
        model = MapAutoencoder(config)
        model.load_state_dict(checkpoint["model_state"])
        models.append((label, model.eval(), checkpoint["train_config"]))
    if include_random_baseline and models:
        _, first, train_config = models[0]
        torch.manual_seed(seed)
        baseline_config = ModelConfig.from_dict({**first.config.to_dict(),
                                                 "skip_connections": False})
        models.append(("random encoder (reference)", MapAutoencoder(baseline_config).eval(),
                       train_config))
    for label, model, train_config in models:
        train, val = dataset.split(train_config["val_fraction"], train_config["split_seed"])
        rng = np.random.default_rng(seed)
        fit = _features(model, train, max_train_frames, batch_size, rng)
        held_out = _features(model, val, max_val_frames, batch_size, rng)
        trained = not label.startswith("random encoder")
        entry: dict[str, Any] = {
            "skip_connections": model.config.skip_connections,
            "latent_dim": model.config.latent_dim,
            "train_frames": len(fit["h"]), "val_frames": len(held_out["h"]),
        }
        if trained:
            entry["recon_mse"] = held_out["recon_mse"]
            entry["h_only_mse"] = held_out["h_only_mse"]
            entry["h_decoder_mse"] = _fresh_decoder_mse(model, fit, held_out, decoder_steps,
                                                        batch_size, seed)
        entry["probe_r2"] = {target: _ridge_r2(fit["h"], fit[target], held_out["h"],
                                               held_out[target]) for target in TARGETS}
        results[label] = entry
    return {"data_root": str(data_root), "frames": dataset.n_frames, "models": results,
            "notes": "MSE on [0,1] pixel values over validation frames; R² of held-out "
                     "ridge probes from h (1 = perfect, 0 = predicting the mean)."}


def write_report(report: dict[str, Any], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``latent_report.json`` and ``latent_report.md`` into `out_dir`, atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = write_atomic(out_dir / "latent_report.json", json.dumps(report, indent=2).encode())
    md_path = write_atomic(out_dir / "latent_report.md", report_markdown(report).encode())
    return json_path, md_path


def report_markdown(report: dict[str, Any]) -> str:
    """The report as a markdown table (one row per model)."""
    lines = [
        f"Latent-quality report on `{report['data_root']}` ({report['frames']} frames).",
        "",
        "| model | skips | recon MSE | from h alone (skips zeroed) | fresh decoder on h | "
        "R² n_agents | R² occupancy | R² mean goal distance |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, entry in report["models"].items():
        r2 = entry["probe_r2"]

        def cell(key: str, entry: dict = entry) -> str:
            return f"{entry[key]:.5f}" if key in entry else "–"

        lines.append(
            f"| {label} | {'yes' if entry['skip_connections'] else 'no'} | {cell('recon_mse')}"
            f" | {cell('h_only_mse')} | {cell('h_decoder_mse')} | {r2['n_agents']:.3f} | "
            f"{r2['occupancy']:.3f} | {r2['mean_goal_distance']:.3f} |")
    lines += ["", report["notes"], ""]
    return "\n".join(lines)


def _features(model: MapAutoencoder, subset: MapSubset, max_frames: int, batch_size: int,
              rng: np.random.Generator) -> dict[str, Any]:
    """h, ground truth, a few maps and the two reconstruction errors on a uniform sample."""
    total = len(subset)
    chosen = np.zeros(total, dtype=bool)
    chosen[rng.choice(total, size=min(max_frames, total), replace=False)] = True
    hs, maps, truth = [], [], {t: [] for t in TARGETS}
    squared, squared_h_only, pixels, offset = 0.0, 0.0, 0, 0
    with torch.inference_mode():
        for chunk in subset.iterate(batch_size, fields=("maps", *TARGETS)):
            take = chosen[offset:offset + len(chunk["maps"])]
            offset += len(chunk["maps"])
            if not take.any():
                continue
            x = maps_to_tensor(chunk["maps"][take])
            h, skips = model.encode(x)
            squared += float(((model.decode(h, skips) - x) ** 2).sum())
            squared_h_only += float(((model.decode(h, None) - x) ** 2).sum())
            pixels += x.numel()
            hs.append(h.numpy())
            maps.append(chunk["maps"][take])
            for target in TARGETS:
                truth[target].append(chunk[target][take].reshape(int(take.sum()), -1))
    result: dict[str, Any] = {"h": np.concatenate(hs), "maps": np.concatenate(maps),
                              "recon_mse": squared / pixels, "h_only_mse": squared_h_only / pixels}
    result.update({t: np.concatenate(v).astype(np.float64) for t, v in truth.items()})
    return result


def _ridge_r2(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray,
              test_y: np.ndarray) -> float:
    """Held-out R² of ridge regression, alpha picked on a slice of the training frames.

    Multi-output targets (the occupancy grid) are scored by the pooled R²:
    1 - sum of squared errors / total sum of squares over all outputs.
    """
    mean, std = train_x.mean(0), train_x.std(0) + 1e-8
    train_x, test_x = (train_x - mean) / std, (test_x - mean) / std
    cut = max(1, int(0.8 * len(train_x)))
    alpha = min(_RIDGE_ALPHAS, key=lambda a: _sse(*_fit(train_x[:cut], train_y[:cut], a),
                                                 train_x[cut:], train_y[cut:]))
    weights, bias = _fit(train_x, train_y, alpha)
    total = float(((test_y - test_y.mean(0)) ** 2).sum())
    if total == 0.0:
        return float("nan")
    return 1.0 - _sse(weights, bias, test_x, test_y) / total


def _fit(x: np.ndarray, y: np.ndarray, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    x_mean, y_mean = x.mean(0), y.mean(0)
    xc = x - x_mean
    weights = np.linalg.solve(xc.T @ xc + alpha * len(x) * np.eye(x.shape[1]),
                              xc.T @ (y - y_mean))
    return weights, y_mean - x_mean @ weights


def _sse(weights: np.ndarray, bias: np.ndarray, x: np.ndarray, y: np.ndarray) -> float:
    if len(x) == 0:
        return 0.0
    return float(((x @ weights + bias - y) ** 2).sum())


def _fresh_decoder_mse(model: MapAutoencoder, fit: dict, held_out: dict, steps: int,
                       batch_size: int, seed: int) -> float:
    """Validation MSE of a no-skip decoder trained for `steps` on the frozen h."""
    torch.manual_seed(seed)
    config = ModelConfig.from_dict({**model.config.to_dict(), "skip_connections": False})
    decoder = MapDecoder(config)
    optimizer = torch.optim.Adam(decoder.parameters(), lr=1e-3)
    train_h = torch.from_numpy(fit["h"])
    train_maps = fit["maps"]
    rng = np.random.default_rng(seed)
    loss_fn = nn.MSELoss()
    for _ in range(steps):
        index = rng.integers(len(train_h), size=batch_size)
        loss = loss_fn(decoder(train_h[index]), maps_to_tensor(train_maps[index]))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    with torch.inference_mode():
        errors = [float(((decoder(torch.from_numpy(h)) - maps_to_tensor(m)) ** 2).sum())
                  for h, m in _chunks(held_out["h"], held_out["maps"], 256)]
    return sum(errors) / (held_out["maps"].size)


def _chunks(h: np.ndarray, maps: np.ndarray, size: int) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    for start in range(0, len(h), size):
        yield h[start:start + size], maps[start:start + size]
