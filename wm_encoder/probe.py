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

4. the spatial probe: the same held-out ridge probes from the spatial feature map that
   "wm-local" gives the policy (enc3, ``FrozenEncoder.encode_spatial``, 128 x 8 x 8),
   bilinearly sampled (`wm_encoder.spatial.sample_bilinear`, the sampler sb3_ext uses) at
   `POINTS_PER_FRAME` points drawn uniformly over each map, to what the map shows within
   `LOCAL_RADIUS_PX` pixels (one enc3 cell, 8 px = 0.25 world units at the default 64 px and
   half_size 1) of the point: ``local_robots``, the mean of the robot channel (local
   occupancy), and ``local_obstacles``, the mean of the wall/obstacle channel. The targets are
   computed from the map image (`wm_encoder.spatial.disc_means`): the shards record no robot
   positions, and the image is exactly what the encoder saw.

For a collection of several scenario families (`wm_encoder.collect`), every R² is also given
per family (``probe_r2_by_scenario``, ``spatial_r2_by_scenario``): the probe is fitted on all
families' training frames and scored on each family's validation frames (NaN where a target
does not vary within the family, e.g. obstacles on the open map away from its border).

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

from mapf_common.files import write_atomic
from wm_encoder.checkpoints import load_checkpoint
from wm_encoder.config import ModelConfig
from wm_encoder.dataset import MapDataset, MapSubset
from wm_encoder.model import MapAutoencoder, MapDecoder, maps_to_tensor
from wm_encoder.spatial import disc_means, feature_coordinates, pixel_coordinates, sample_bilinear

TARGETS = ("n_agents", "occupancy", "mean_goal_distance")
SPATIAL_TARGETS = ("local_robots", "local_obstacles")
"""Targets of the spatial probe: map channels 0 (robots) and 2 (walls, obstacles) near a point."""
SPATIAL_STAGE = 3
"""The conv stage probed: enc3, the one ``FrozenEncoder.encode_spatial`` gives "wm-local"."""
SPATIAL_ORIGIN_PX = 0.5
"""Pixel coordinate of enc3 cell 0's centre (``FrozenEncoder.spatial_origin_px``)."""
POINTS_PER_FRAME = 4
"""Uniform random points per frame at which the spatial probe reads the feature map."""
LOCAL_RADIUS_PX = 8.0
"""Radius (pixels) of the disc whose map content the spatial probe predicts: one enc3 cell."""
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
        groups = held_out["scenario"]
        families = sorted(set(groups.tolist()))
        by_family: dict[str, dict[str, float]] = {name: {} for name in families}
        entry["probe_r2"] = {}
        for target in TARGETS:
            entry["probe_r2"][target], per = _ridge_r2_groups(
                fit["h"], fit[target], held_out["h"], held_out[target], groups)
            for name in families:
                by_family[name][target] = per[name]
        point_groups = np.repeat(groups, POINTS_PER_FRAME)
        spatial_by_family: dict[str, dict[str, float]] = {name: {} for name in families}
        entry["spatial_r2"] = {}
        entry["spatial_dim"] = int(fit["f"].shape[1])
        for k, target in enumerate(SPATIAL_TARGETS):
            entry["spatial_r2"][target], per = _ridge_r2_groups(
                fit["f"], fit["local"][:, k], held_out["f"], held_out["local"][:, k],
                point_groups)
            for name in families:
                spatial_by_family[name][target] = per[name]
        if len(families) > 1:
            entry["probe_r2_by_scenario"] = by_family
            entry["spatial_r2_by_scenario"] = spatial_by_family
        results[label] = entry
    return {"data_root": str(data_root), "frames": dataset.n_frames, "models": results,
            "spatial": {"stage": SPATIAL_STAGE, "points_per_frame": POINTS_PER_FRAME,
                        "radius_px": LOCAL_RADIUS_PX},
            "notes": "MSE on [0,1] pixel values over validation frames; R² of held-out "
                     "ridge probes from h (1 = perfect, 0 = predicting the mean); spatial R²: "
                     f"from enc3 sampled bilinearly at {POINTS_PER_FRAME} uniform points per "
                     f"frame, to the mean robot / obstacle channel within {LOCAL_RADIUS_PX:g} px "
                     "of the point."}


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
        "R² n_agents | R² occupancy | R² mean goal distance | spatial R² local robots | "
        "spatial R² local obstacles |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, entry in report["models"].items():
        r2 = entry["probe_r2"]

        def cell(key: str, entry: dict = entry) -> str:
            return f"{entry[key]:.5f}" if key in entry else "–"

        lines.append(
            f"| {label} | {'yes' if entry['skip_connections'] else 'no'} | {cell('recon_mse')}"
            f" | {cell('h_only_mse')} | {cell('h_decoder_mse')} | {r2['n_agents']:.3f} | "
            f"{r2['occupancy']:.3f} | {r2['mean_goal_distance']:.3f} | "
            f"{_spatial_cell(entry, 'local_robots')} | {_spatial_cell(entry, 'local_obstacles')} |")
    families = sorted({name for entry in report["models"].values()
                       for name in entry.get("probe_r2_by_scenario", {})})
    if families:
        lines += ["", "R² per scenario family (fitted on all families, scored on each):", "",
                  "| model | family | R² n_agents | R² occupancy | R² mean goal distance | "
                  "spatial R² local robots | spatial R² local obstacles |",
                  "|---|---|---|---|---|---|---|"]
        for label, entry in report["models"].items():
            for name in families:
                h_r2 = entry["probe_r2_by_scenario"][name]
                f_r2 = entry["spatial_r2_by_scenario"][name]
                lines.append(f"| {label} | {name} | " + " | ".join(
                    f"{value:.3f}" for value in (*h_r2.values(), *f_r2.values())) + " |")
    lines += ["", report["notes"], ""]
    return "\n".join(lines)


def _spatial_cell(entry: dict[str, Any], target: str) -> str:
    """A spatial R² (reports written before the spatial probe have none: a dash)."""
    value = entry.get("spatial_r2", {}).get(target)
    return "–" if value is None else f"{value:.3f}"


def _features(model: MapAutoencoder, subset: MapSubset, max_frames: int, batch_size: int,
              rng: np.random.Generator) -> dict[str, Any]:
    """h, ground truth, a few maps and the two reconstruction errors on a uniform sample."""
    total = len(subset)
    chosen = np.zeros(total, dtype=bool)
    chosen[rng.choice(total, size=min(max_frames, total), replace=False)] = True
    hs, maps, truth = [], [], {t: [] for t in TARGETS}
    local_features, local_truth = [], []
    scenarios = subset.frame_scenarios()[chosen]
    squared, squared_h_only, pixels, offset = 0.0, 0.0, 0, 0
    with torch.inference_mode():
        for chunk in subset.iterate(batch_size, fields=("maps", *TARGETS)):
            take = chosen[offset:offset + len(chunk["maps"])]
            offset += len(chunk["maps"])
            if not take.any():
                continue
            x = maps_to_tensor(chunk["maps"][take])
            h, skips = model.encode(x)
            f, local = spatial_samples(skips[SPATIAL_STAGE - 1].permute(0, 2, 3, 1).numpy(),
                                       chunk["maps"][take], rng)
            local_features.append(f)
            local_truth.append(local)
            squared += float(((model.decode(h, skips) - x) ** 2).sum())
            squared_h_only += float(((model.decode(h, None) - x) ** 2).sum())
            pixels += x.numel()
            hs.append(h.numpy())
            maps.append(chunk["maps"][take])
            for target in TARGETS:
                truth[target].append(chunk[target][take].reshape(int(take.sum()), -1))
    result: dict[str, Any] = {"h": np.concatenate(hs), "maps": np.concatenate(maps),
                              "recon_mse": squared / pixels, "h_only_mse": squared_h_only / pixels,
                              "f": np.concatenate(local_features).astype(np.float64),
                              "local": np.concatenate(local_truth), "scenario": scenarios}
    result.update({t: np.concatenate(v).astype(np.float64) for t, v in truth.items()})
    return result


def spatial_samples(features: np.ndarray, maps: np.ndarray, rng: np.random.Generator,
                    points_per_frame: int = POINTS_PER_FRAME,
                    radius_px: float = LOCAL_RADIUS_PX) -> tuple[np.ndarray, np.ndarray]:
    """Features and local ground truth at uniform random points of each map.

    Args:
        features: (B, s, s, C) spatial feature maps of `maps`, channels last.
        maps: (B, S, S, 3) uint8, the maps the features were computed from.
        rng: draws `points_per_frame` normalized positions per map, uniform in [-1, 1]^2.
        points_per_frame: points per map.
        radius_px: radius of the disc of `wm_encoder.spatial.disc_means`.

    Returns:
        (B * points_per_frame, C) float32 features bilinearly sampled at the points (map b's
        points at rows b * points_per_frame ...), and (B * points_per_frame, 2) float64: the
        mean robot channel and the mean obstacle channel within `radius_px` of each point.
    """
    count, size = len(maps), maps.shape[1]
    positions = rng.uniform(-1.0, 1.0, size=(count * points_per_frame, 2))
    scene = np.repeat(np.arange(count), points_per_frame)
    rows, cols = feature_coordinates(positions, size, features.shape[1], SPATIAL_ORIGIN_PX)
    f = sample_bilinear(np.ascontiguousarray(features, np.float32), scene, rows, cols)
    return f, disc_means(maps, scene, *pixel_coordinates(positions, size), radius_px)


def _ridge_r2_groups(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray,
                     test_y: np.ndarray, groups: np.ndarray
                     ) -> tuple[float, dict[str, float]]:
    """`_ridge_r2` over all test rows, and per group of rows (one fit, scored on each group)."""
    fitted = _ridge_fit(train_x, train_y)
    per = {str(name): _r2(fitted, test_x[groups == name], test_y[groups == name])
           for name in np.unique(groups)}
    return _r2(fitted, test_x, test_y), per


def _ridge_r2(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray,
              test_y: np.ndarray) -> float:
    """Held-out R² of ridge regression, alpha picked on a slice of the training frames.

    Multi-output targets (the occupancy grid) are scored by the pooled R²:
    1 - sum of squared errors / total sum of squares over all outputs.
    """
    return _r2(_ridge_fit(train_x, train_y), test_x, test_y)


def _ridge_fit(train_x: np.ndarray, train_y: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(weights, bias, feature mean, feature std) of ridge regression on standardized x.

    Alpha is chosen on the last 20 % of the training rows.
    """
    mean, std = train_x.mean(0), train_x.std(0) + 1e-8
    train_x = (train_x - mean) / std
    cut = max(1, int(0.8 * len(train_x)))
    alpha = min(_RIDGE_ALPHAS, key=lambda a: _sse(*_fit(train_x[:cut], train_y[:cut], a),
                                                 train_x[cut:], train_y[cut:]))
    return (*_fit(train_x, train_y, alpha), mean, std)


def _r2(fitted: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], test_x: np.ndarray,
        test_y: np.ndarray) -> float:
    """Pooled R² of a `_ridge_fit` on test rows; NaN when the target does not vary there."""
    weights, bias, mean, std = fitted
    total = float(((test_y - test_y.mean(0)) ** 2).sum()) if len(test_y) else 0.0
    if total <= 1e-12 * max(1, test_y.size):
        return float("nan")
    return 1.0 - _sse(weights, bias, (test_x - mean) / std, test_y) / total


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
