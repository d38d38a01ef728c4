"""`GatherRolloutBuffer`: SB3's RolloutBuffer with its minibatches gathered by torch.

SB3's ``RolloutBuffer._get_samples`` indexes each flattened numpy array with the minibatch's
indices (one single-threaded copy) and then passes the result to ``th.tensor`` (a second
copy). For MAPPO, whose per-agent observation carries all agents' observations (294 floats at
N=20), that is two 12 MB copies per minibatch. On the CPU this buffer instead views each
flattened array as a tensor (``th.from_numpy``, no copy) and gathers the minibatch rows with
``index_select``: one copy, on torch's threads. The samples are the same values in the same
order (tested), so training is unchanged; ``benchmarks/bench_buffer.py`` measures the gain.
Other devices keep SB3's path.

`sb3_ext.runs.ppo_kwargs` passes it to ``PPO(rollout_buffer_class=...)``, SB3's documented
hook for the rollout buffer.
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

_FIELDS = ("observations", "actions", "values", "log_probs", "advantages", "returns")


class GatherRolloutBuffer(RolloutBuffer):
    """A ``RolloutBuffer`` whose CPU minibatches are one torch gather per field."""

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None
                     ) -> RolloutBufferSamples:
        if self.device.type != "cpu":
            return super()._get_samples(batch_inds, env)
        index = th.from_numpy(np.ascontiguousarray(batch_inds, dtype=np.int64))
        observations, actions, values, log_probs, advantages, returns = (
            th.from_numpy(getattr(self, name)).index_select(0, index) for name in _FIELDS)
        return RolloutBufferSamples(observations, actions.float(), values.flatten(),
                                    log_probs.flatten(), advantages.flatten(),
                                    returns.flatten())
