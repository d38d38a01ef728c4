"""mapf_common: the generic helpers every package of the project shares.

They know nothing of navigation, world models or PPO, and import nothing of ours:

- `mapf_common.files`: atomic writes, the symlink and confinement rules of output paths;
- `mapf_common.folder_lock`: one writer per output folder;
- `mapf_common.command_line`: the error contract of every command (``@command``);
- `mapf_common.provenance`: which source code produced a file;
- `mapf_common.fields`: the one validator of our frozen config dataclasses;
- `mapf_common.headers`: the one format/version check of our file formats;
- `mapf_common.lazy`: the lazy public face (PEP 562) of a package.

Every other package may import it; importing it (or any of its modules) loads neither torch
nor pymunk. This ``__init__`` imports nothing.
"""
