"""Configuration layer: TOML files -> validated frozen dataclasses, and output folders.

Knows nothing of JAX or MuJoCo. :mod:`.schema` is the validation layer every input goes through,
:mod:`.walker_config` the walker's parameters (``configs/*.toml``), :mod:`.outputs` the checked,
atomically written output folders. The walker-config API is re-exported here.
"""

from mjx_walker.config.schema import ConfigError
from mjx_walker.config.walker_config import (
    JOINTS, MUSCLES, RESET_MODES, WalkerConfig, config_from_dict, config_to_dict, default_config_path,
    dumps_toml, field_spec, get_dotted, load_config, load_dict, package_dir, parse_override, resolve_config,
    set_dotted, steps_of,
)

__all__ = ["ConfigError", "JOINTS", "MUSCLES", "RESET_MODES", "WalkerConfig", "config_from_dict", "config_to_dict",
           "default_config_path", "dumps_toml", "field_spec", "get_dotted", "load_config", "load_dict",
           "package_dir", "parse_override", "resolve_config", "set_dotted", "steps_of"]
