"""wm_encoder: the world model of WM-MAPPO.

Collect global maps from random-policy rollouts of `mapf_env` (`wm_encoder.collect`), train a
convolutional autoencoder with skip connections on them (`wm_encoder.training`), export its frozen
encoder (`wm_encoder.export`), which turns a map into a context vector h, and check what h
carries (`wm_encoder.probe`). The ``wm-encoder`` command wraps all four.

What users call is importable from the package itself::

    from wm_encoder import load_encoder
    encoder = load_encoder("encoder.pt")        # a FrozenEncoder
    h = encoder.encode(maps)                    # uint8 (B, 64, 64, 3) -> float32 (B, 64)

These names are resolved on first use (PEP 562), so ``import wm_encoder`` loads neither torch
nor `mapf_env`; only `wm_encoder.collect` imports `mapf_env`.
"""

from mapf_common.lazy import lazy_attributes

_PUBLIC = {
    "CollectConfig": "wm_encoder.config",
    "ModelConfig": "wm_encoder.config",
    "TrainConfig": "wm_encoder.config",
    "MapDataset": "wm_encoder.dataset",
    "MapAutoencoder": "wm_encoder.model",
    "train_on_dataset": "wm_encoder.training",
    "export_encoder": "wm_encoder.export",
    "load_encoder": "wm_encoder.export",
    "FrozenEncoder": "wm_encoder.export",
    "probe_report": "wm_encoder.probe",
}


__getattr__, __dir__ = lazy_attributes(__name__, _PUBLIC)

__all__ = sorted(_PUBLIC)
