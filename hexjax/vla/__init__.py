"""The HEX policy (VLM + history query cache, UPP + MoE, flow-matching action expert) in JAX/Flax.

The data contract with the dataset reader and the rollout (``Observation``, ``Batch``,
``PolicyOutput``, ``HistoryCache`` and every shape) is documented in ``hexjax.vla.batch``.
"""

from hexjax.vla.batch import Batch, HistoryCache, Observation, PolicyOutput, Routing
from hexjax.vla.config import (
    ActionConfig,
    HexConfig,
    MoEConfig,
    UPPConfig,
    VLMConfig,
    get_config,
    names,
)
from hexjax.vla.params import cast_params, param_breakdown, param_count
from hexjax.vla.policy import HexPolicy
from hexjax.vla.tokenizer import ByteTokenizer
from hexjax.vla.vlm import TransformerVLM, VLMBackbone, VLMOutput

__all__ = [
    "ActionConfig",
    "Batch",
    "ByteTokenizer",
    "HexConfig",
    "HexPolicy",
    "HistoryCache",
    "MoEConfig",
    "Observation",
    "PolicyOutput",
    "Routing",
    "TransformerVLM",
    "UPPConfig",
    "VLMBackbone",
    "VLMConfig",
    "VLMOutput",
    "cast_params",
    "get_config",
    "names",
    "param_breakdown",
    "param_count",
]
