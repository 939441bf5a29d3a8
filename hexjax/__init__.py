"""hexjax: HEX (Humanoid-aligned EXperts) whole-body VLA for humanoids, in JAX/Flax on MJX.

Subpackages, each importing only those above it in this list:

- ``hexjax.embodiment``: robots, canonical body-part slots, state packing.
- ``hexjax.sim``: the MJX environment base, cameras, tasks.
- ``hexjax.wbc``: reference motions and whole-body controller training.
- ``hexjax.vla``: the HEX policy (VLM + history cache, UPP + MoE, flow-matching action expert).
- ``hexjax.data``: demonstration episodes and datasets.

Importing ``hexjax`` does nothing else: no device, no download, no flag.
"""

__version__ = "0.1.0"
