"""YAML configs validated into dataclasses that hold the defaults."""
from .schema import describe, from_dict, option, to_dict
from .loader import (TASKS, available_tasks, check_inputs, config_class, config_from_data, dump_config, load_config,
                     load_run_config)

__all__ = ["option", "from_dict", "to_dict", "describe", "TASKS", "available_tasks", "config_class",
           "config_from_data", "check_inputs", "dump_config", "load_config", "load_run_config"]
