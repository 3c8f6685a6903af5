"""The policy registry: every folder ``eril/policy/<name>/`` with a configuration and a model.

Adding a policy is one new folder: ``configuration_<name>.py`` defines a
:class:`~eril.policy.base.PolicyConfig` subclass whose ``type`` is ``<name>``, and
``modeling_<name>.py`` a :class:`~eril.policy.base.KeyframePolicy` subclass whose
``config_class`` is that configuration. Behaviour cloning, checkpoints, fine-tuning and
evaluation go through :func:`make_policy` and :func:`make_config` only.
"""

from __future__ import annotations

import importlib
import pkgutil
from functools import cache
from pathlib import Path

from eril.errors import ErilError
from eril.policy import DEFAULT_POLICY  # noqa: F401  (re-exported)
from eril.policy.base import KeyframePolicy, PolicyConfig


class UnknownPolicyError(ErilError, KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


@cache
def _registry() -> dict[str, tuple[type[PolicyConfig], type[KeyframePolicy]]]:
    found = {}
    package = Path(__file__).parent
    for module in pkgutil.iter_modules([str(package)]):
        name = module.name
        if not module.ispkg or not (package / name / f"configuration_{name}.py").exists():
            continue
        config_module = importlib.import_module(f"eril.policy.{name}.configuration_{name}")
        model_module = importlib.import_module(f"eril.policy.{name}.modeling_{name}")
        configs = [
            v for v in vars(config_module).values() if isinstance(v, type) and issubclass(v, PolicyConfig)
            and getattr(v, "type", "") == name
        ]  # fmt: skip
        if len(configs) != 1:
            raise ImportError(f"eril/policy/{name}/configuration_{name}.py: define one PolicyConfig of type {name!r}")
        models = [
            v for v in vars(model_module).values() if isinstance(v, type) and issubclass(v, KeyframePolicy)
            and v.config_class is configs[0]
        ]  # fmt: skip
        if len(models) != 1:
            raise ImportError(f"eril/policy/{name}/modeling_{name}.py must define one KeyframePolicy for {configs[0]}")
        found[name] = (configs[0], models[0])
    return found


def policy_names() -> list[str]:
    """The registered policies, the default first."""
    names = sorted(_registry())
    return sorted(names, key=lambda n: n != DEFAULT_POLICY)


def config_class(name: str) -> type[PolicyConfig]:
    if name not in _registry():
        raise UnknownPolicyError(f"unknown policy {name!r}; registered policies: {', '.join(policy_names())}")
    return _registry()[name][0]


def make_config(name: str, **fields) -> PolicyConfig:
    """A configuration of policy ``name``; unknown fields are refused with the known ones listed."""
    cls = config_class(name)
    known = set(cls.__dataclass_fields__)
    unknown = sorted(set(fields) - known)
    if unknown:
        raise ErilError(f"policy {name!r} has no settings {unknown}; its settings: {sorted(known)}")
    return cls(**fields)


def make_policy(config: PolicyConfig) -> KeyframePolicy:
    """The model of a configuration (untrained)."""
    for cfg_cls, model_cls in _registry().values():
        if type(config) is cfg_cls:
            return model_cls(config)
    raise UnknownPolicyError(f"no registered policy takes a {type(config).__name__}")
