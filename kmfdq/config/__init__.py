"""Study configs: the schema (``schema``), YAML loading and validation (``loader``), dotted keys and
``--set`` overrides (``overrides``) and what names a compiled program (``keys``)."""

from kmfdq.config.schema import *  # noqa: F401,F403
from kmfdq.config.schema import _join  # noqa: F401
from kmfdq.errors import ConfigError  # noqa: F401
