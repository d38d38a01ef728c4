"""wm_encoder: the world model of WM-MAPPO.

Collect global maps from random-policy rollouts of `mapf_env` (`wm_encoder.collect`), train a
convolutional autoencoder with skip connections on them (`wm_encoder.train`), export its frozen
encoder (`wm_encoder.export.load_encoder`), which turns a map into a context vector h, and
check what h carries (`wm_encoder.probe`). The ``wm-encoder`` command wraps all four.

Submodules are imported on demand; only `wm_encoder.collect` imports `mapf_env`.
"""
