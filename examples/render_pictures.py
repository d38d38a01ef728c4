"""Draw the documentation's pictures: an episode GIF and one frame per scenario family.

    python examples/render_pictures.py --out docs/figures

Writes ``episode.gif`` (the heuristic controller, 20 robots on ``open``, every 4th step,
a 16-colour palette so that the file stays small) and ``family_<name>.png`` (the first frame
of seed 0 of every family with 40 robots; ``dense`` at its capacity, which is its point).
Frames come from ``render_mode="rgb_array"``; the files are written atomically.
"""

import argparse
import io
from pathlib import Path

from PIL import Image

import mapf_env
from mapf_common.files import write_atomic

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="docs/figures")
parser.add_argument("--resolution", type=int, default=256)
args = parser.parse_args()
out = Path(args.out)


def encoded(image: Image.Image, **options: object) -> bytes:
    """`image` saved to bytes in the format of `options` (PIL's ``save`` keywords)."""
    buffer = io.BytesIO()
    image.save(buffer, **options)
    return buffer.getvalue()


env = mapf_env.parallel_env(n_agents=20, render_mode="rgb_array",
                            render_resolution=args.resolution)
observations, _ = env.reset(seed=3)
controller = mapf_env.HeuristicController(env.config)
frames, step = [env.render()], 0
while env.agents:
    observations, *_ = env.step(controller(observations))
    step += 1
    if step % 4 == 0:
        frames.append(env.render())
frames += [frames[-1]] * 3  # rest on the last frame before the loop starts again
images = [Image.fromarray(frame).quantize(colors=16, method=Image.Quantize.MEDIANCUT,
                                          dither=Image.Dither.NONE) for frame in frames]
write_atomic(out / "episode.gif", encoded(images[0], format="GIF", save_all=True,
                                          append_images=images[1:], duration=160, loop=0,
                                          optimize=True))
print(f"{out / 'episode.gif'}: {len(frames)} frames of a {step}-step episode")

for family in mapf_env.FAMILY_IDS:
    capacity = mapf_env.max_agents(mapf_env.NavigationConfig(scenario=family))
    n_agents = capacity if family == "dense" else min(40, capacity)
    env = mapf_env.parallel_env(scenario=family, n_agents=n_agents, render_mode="rgb_array",
                                render_resolution=args.resolution)
    env.reset(seed=0)
    path = out / f"family_{family}.png"
    write_atomic(path, encoded(Image.fromarray(env.render()).quantize(colors=32), format="PNG",
                                    optimize=True))
    print(f"{path}: {n_agents} robots")
