"""Study configs: the schema (``schema``), YAML loading and validation (``loader``), dotted keys and
``--set`` overrides (``overrides``) and what names a compiled program (``keys``)."""

from kmfdq.config.schema import *  # noqa: F401,F403
from kmfdq.config.schema import __all__ as _schema_all
from kmfdq.config.loader import coerce, from_dict, load, migrate, read, to_dict
from kmfdq.config.overrides import get, is_int, parse_sets, replace, with_overrides
from kmfdq.config.keys import ProgramKey, traced
from kmfdq.errors import ConfigError

__all__ = [*_schema_all, "coerce", "from_dict", "load", "migrate", "read", "to_dict", "get", "is_int", "parse_sets",
           "replace", "with_overrides", "ProgramKey", "traced", "ConfigError"]
