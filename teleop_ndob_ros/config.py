"""Load ``config/teleop.yaml`` (a ROS 2 parameters file) and its named scenarios.

The file is the ROS 2 params format, so it can also be passed to a node with
``--ros-args --params-file``::

    /**:                       # shared by every node: CommonParams
      ros__parameters: {rate_hz: 1000.0, ...}
    slave_sim:                 # one section per node: SlaveSimParams, ...
      ros__parameters: {arm.payload_kg: 30.0, ...}
    /scenario/constant_disturbance/slave_sim:      # a named scenario's overrides
      ros__parameters: {disturbance.kind: constant}

A scenario section is a fully qualified node name in namespace ``/scenario/<name>``, which no
real node has, so ROS ignores it; ``/scenario/<name>/all`` overrides the shared values. The
``paper`` scenario is the file itself. Every problem raises :class:`ConfigError` naming the
key, the value and what was expected, before any node starts.
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import yaml

# Re-exported: config is where callers look for them.
from .config_files import EXAMPLE_ROBOTS_DIR as EXAMPLE_ROBOTS_DIR
from .config_files import EXAMPLE_URDFS as EXAMPLE_URDFS
from .config_files import ConfigError as ConfigError
from .config_files import default_config_path as default_config_path
from .config_files import is_urdf as is_urdf
from .config_files import urdf_file as urdf_file
from .core.grid import NS_PER_S, SampleGrid
from .params import (
    NODE_NAMES,
    NODE_PARAMS,
    CommonParams,
    ParamError,
    RigParams,
    from_flat,
    to_flat,
)
from .robot_config import robot_sizes_of, with_robots
from .userfiles import MAX_PARAMS_BYTES, read_user_text

SCENARIO_PREFIX = '/scenario/'
SHARED_KEYS = ('/**', '**')


# ROS 2 reads a params file with rcl_yaml_param_parser: an unquoted scalar that C's strtod
# reads whole is a double. PyYAML's YAML 1.1 float needs a '.' and a signed exponent, so
# `1e300`, `1E5` and `1.0e300` would be strings to it (only `1.0e+300` a float). This loader
# adds the exponent forms strtod reads; a value strtod overflows (1e400) stays a string, as
# in ROS, and is refused as "expected a number".
_ROS_EXP_FLOAT = re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$')
_ROS_FLOAT_TAG = 'tag:teleop-ndob,2026:ros-double'


class RosParamsLoader(yaml.SafeLoader):
    """PyYAML's safe loader with the number syntax of ROS 2's params files."""


def _construct_ros_double(loader: yaml.SafeLoader, node: yaml.Node) -> float | str:
    text = str(loader.construct_scalar(node))  # type: ignore[arg-type]
    value = float(text)
    return value if math.isfinite(value) else text


class _RosParamsCLoader(getattr(yaml, 'CSafeLoader', yaml.SafeLoader)):  # type: ignore[misc]
    """The same on libyaml's parser (a recorded run's params: 0.1 s less per bag read); on
    an error the text is parsed again by :class:`RosParamsLoader` for its messages."""


for _loader in (RosParamsLoader, _RosParamsCLoader):
    _loader.add_implicit_resolver(_ROS_FLOAT_TAG, _ROS_EXP_FLOAT, list('-+0123456789.'))
    _loader.add_constructor(_ROS_FLOAT_TAG, _construct_ros_double)


def _load_yaml(path: Path) -> dict[str, Any]:
    text = read_user_text(path, max_bytes=MAX_PARAMS_BYTES, error=ConfigError,
                          what='a ROS 2 params YAML file')
    return _parse_yaml(text, path)


def _parse_yaml(text: str, path: Path) -> dict[str, Any]:
    try:
        try:
            data = yaml.load(text, Loader=_RosParamsCLoader)  # safe loaders: no python tags
        except yaml.YAMLError:
            data = yaml.load(text, Loader=RosParamsLoader)  # its messages show the line
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping of node names to ros__parameters, '
                          f'got {type(data).__name__}')
    return data


def _params_of(path: Path, section: str, body: Any) -> dict[str, Any]:
    if not isinstance(body, dict) or set(body) != {'ros__parameters'}:
        raise ConfigError(f'{path}: section {section!r}: expected exactly one key '
                          f"'ros__parameters', got {body!r}")
    params = body['ros__parameters'] or {}
    if not isinstance(params, dict):
        raise ConfigError(f'{path}: {section}.ros__parameters: expected a mapping, '
                          f'got {params!r}')
    return _flatten_nested(params)


def _flatten_nested(d: dict[str, Any], prefix: str = '') -> dict[str, Any]:
    # ROS accepts both `arm.l1_m: 0.6` and nested `arm: {l1_m: 0.6}`.
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten_nested(v, key + '.'))
        else:
            out[key] = v
    return out


@dataclasses.dataclass(frozen=True)
class LoadedConfig:
    """The sections of a file: the base values and each scenario's overrides."""

    path: Path
    base: dict[str, dict[str, Any]]  # 'common' or node name -> flat values
    scenarios: dict[str, dict[str, dict[str, Any]]]

    def scenario_names(self) -> list[str]:
        return ['paper', *sorted(s for s in self.scenarios if s != 'paper')]


def load_config(path: str | Path | None = None) -> LoadedConfig:
    """Read and structurally check a config file (no value validation yet)."""
    p = Path(path) if path is not None else default_config_path()
    return _structure(_load_yaml(p), p)


def load_config_text(text: str, *, source: str) -> LoadedConfig:
    """:func:`load_config` of a params file's text (e.g. one recorded in a bag), with
    ``source`` naming it in errors."""
    return _structure(_parse_yaml(text, Path(source)), Path(source))


def _structure(data: dict[str, Any], p: Path) -> LoadedConfig:
    base: dict[str, dict[str, Any]] = {}
    scenarios: dict[str, dict[str, dict[str, Any]]] = {}
    for section, body in data.items():
        section = str(section)
        params = _params_of(p, section, body)
        if section in SHARED_KEYS:
            base['common'] = params
        elif section in NODE_NAMES or section.lstrip('/') in NODE_NAMES:
            base[section.lstrip('/')] = params
        elif section.startswith(SCENARIO_PREFIX):
            parts = section[len(SCENARIO_PREFIX):].split('/')
            target = 'common' if len(parts) == 2 and parts[1] in ('all', '**') else (
                parts[1] if len(parts) == 2 else '')
            if target != 'common' and target not in NODE_NAMES:
                raise ConfigError(
                    f'{p}: section {section!r}: expected /scenario/<name>/<node> with node '
                    f"one of {[*NODE_NAMES, 'all']}")
            scenarios.setdefault(parts[0], {})[target] = params
        else:
            raise ConfigError(f'{p}: unknown section {section!r}: expected /**, one of '
                              f'{list(NODE_NAMES)} or /scenario/<name>/<node>')
    return LoadedConfig(path=p, base=base, scenarios=scenarios)


def resolve(cfg: LoadedConfig, scenario: str = 'paper',
            overrides: dict[str, dict[str, Any]] | None = None) -> RigParams:
    """The complete, validated parameter set: defaults <- file <- scenario <- overrides.

    :param overrides: ``{'common' or node: {dotted key: value}}``, e.g. from CLI flags.
    :raises ConfigError: unknown scenario, unknown key, wrong type/size/range, bad gains.
    """
    if scenario != 'paper' and scenario not in cfg.scenarios:
        raise ConfigError(f'scenario {scenario!r}: unknown; expected one of '
                          f'{cfg.scenario_names()} (defined in {cfg.path})')
    layers = [cfg.base, cfg.scenarios.get(scenario, {}), overrides or {}]
    merged: dict[str, dict[str, Any]] = {}
    for layer in layers:
        for target, values in layer.items():
            merged.setdefault(target, {}).update(values)
    sizes = robot_sizes_of(merged, f'{cfg.path} (scenario {scenario!r})')
    try:
        common = from_flat(CommonParams, merged.get('common', {}), '/**.', sizes.get('common'))
        nodes = {name: from_flat(NODE_PARAMS[name], merged.get(name, {}), f'{name}.',
                                 sizes.get(name))
                 for name in NODE_NAMES}
    except ParamError as exc:
        raise ConfigError(f'{cfg.path} (scenario {scenario!r}): {exc}') from None
    rig = RigParams(common=common, **nodes)
    rig = with_link(rig)
    rig = with_robots(rig, f'{cfg.path} (scenario {scenario!r})')
    _check_semantics(rig, cfg.path, scenario)
    return rig


def sample_grid(rig: RigParams) -> SampleGrid:
    """The run's sample grid: ``/**.rate_hz``, ``duration_s``, ``start_time_s``."""
    c = rig.common
    return SampleGrid.of(c.rate_hz, c.duration_s, c.start_time_s)


def _check_semantics(rig: RigParams, path: Path, scenario: str) -> None:
    # Gains and cross-field rules, checked with the same functions the nodes use.
    from .core.errors import CoreError
    from .core.ndob import validate_observer_gain
    from .core.ttc import validate_tracking_gains

    where = f'{path} (scenario {scenario!r})'
    n = len(rig.common.joints)
    grid = sample_grid(rig)
    h_s = grid.h_s  # the gains must suit the sample rate (issue 16.8)
    for key, value in (('ndob.L', rig.ndob.L), ('ttc.p1', rig.ttc.p1), ('ttc.p2', rig.ttc.p2)):
        if len(value) != n * n:
            raise ConfigError(f'{where}: {key}: expected {n * n} values ({n}x{n} for {n} '
                              f'joints, row-major), got {len(value)}: {list(value)}')
    try:
        validate_observer_gain(rig.ndob.L, n, h_s)
    except CoreError as exc:
        raise ConfigError(f'{where}: ndob.L = {list(rig.ndob.L)}: {exc}') from None
    try:
        validate_tracking_gains(rig.ttc.p1, rig.ttc.p2, n, h_s)
    except CoreError as exc:
        raise ConfigError(f'{where}: ttc.p1/p2 = {list(rig.ttc.p1)}/{list(rig.ttc.p2)}: '
                          f'{exc}') from None
    c = rig.common
    if c.t_from_s >= c.duration_s:
        raise ConfigError(f'{where}: /**.t_from_s = {c.t_from_s}: expected less than '
                          f'duration_s = {c.duration_s}')
    if abs(grid.period_ns * c.rate_hz - NS_PER_S) > 1e-6 * NS_PER_S:
        raise ConfigError(f'{where}: /**.rate_hz = {c.rate_hz}: expected a rate whose period '
                          'is a whole number of nanoseconds')
    if len(set(c.joints)) != len(c.joints):
        raise ConfigError(f'{where}: /**.joints = {list(c.joints)}: expected distinct names')


def load_rig(path: str | Path | None = None, scenario: str = 'paper',
             overrides: dict[str, dict[str, Any]] | None = None) -> RigParams:
    """:func:`load_config` then :func:`resolve`."""
    return resolve(load_config(path), scenario, overrides)


def node_params_yaml(rig: RigParams) -> dict[str, Any]:
    """The resolved set as a ROS 2 params mapping (``/**`` and one section per node), with
    floats written as floats so ROS types every value as declared. Empty lists (the
    ``robot.*`` lists of an analytic arm) are left out: rcl leaves an empty YAML sequence
    uninitialised, and the node's declared default is that same empty list."""
    out: dict[str, Any] = {'/**': {'ros__parameters': to_flat(rig.common)}}
    for name in NODE_NAMES:
        out[name] = {'ros__parameters': {k: v for k, v in to_flat(rig.node(name)).items()
                                         if v != []}}
    if rig.master_sim.feedback.enabled:
        out['human_force']['ros__parameters']['impedance'] = True
    return out


def write_params_file(rig: RigParams, path: Path) -> Path:
    """Write :func:`node_params_yaml` to ``path`` for ``--params-file``; bilateral: with
    the master's model and start under ``master.*`` in ``human_force``'s section (the
    operator's intended path, core/human.py, is the master's own), and the link's
    parameters under ``link.*`` in ``master_sim``'s (the slave→master path of ``d̂``)."""
    out = node_params_yaml(rig)
    if rig.master_sim.feedback.enabled:
        out['human_force']['ros__parameters'].update(
            {f'master.{k}': v for k, v in to_flat(rig.master_sim).items()
             if v != [] and not k.startswith('feedback.')})
        # the slave→master path of d̂ is the link's model (scenario.feedback_link)
        out['master_sim']['ros__parameters'].update(
            {f'link.{k}': v for k, v in to_flat(rig.link).items()})
    path.write_text(yaml.safe_dump(out, sort_keys=False))
    return path


def with_link(rig: RigParams) -> RigParams:
    """``rig`` with ``ttc.link.enabled`` = ``link.enabled``: the ttc takes the master from
    the link exactly when the link node runs (docs/network.md)."""
    if rig.ttc.link.enabled == rig.link.enabled:
        return rig
    return dataclasses.replace(rig, ttc=dataclasses.replace(
        rig.ttc, link=dataclasses.replace(rig.ttc.link, enabled=rig.link.enabled)))
