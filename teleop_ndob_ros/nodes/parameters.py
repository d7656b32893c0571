"""Parameters on a node: one ``ParameterDescriptor`` per dataclass field, and live updates.

:func:`declare_params` declares a parameter dataclass on a node (its fields flattened with
dots) and returns the filled, validated instance. :class:`LiveParameters` takes live
updates of the fields marked ``live`` the way rclpy's demos do
(``demo_nodes_py/parameters/set_parameters_callback.py``): an ``on_set`` callback only
validates (:meth:`LiveParameters.check_live_params`), so a rejected update changes
nothing, and a ``post_set`` callback, called once the values are set, applies them
(:meth:`LiveParameters.apply_live_params`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core.errors import CoreError
from ..params import (
    FieldSpec,
    ParamError,
    apply_flat,
    check_value,
    flat_fields,
    free_sizes,
    from_flat,
)
from .convert import BadInputError

_SCALAR_TYPES = {float: ParameterType.PARAMETER_DOUBLE, int: ParameterType.PARAMETER_INTEGER,
                 bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}
_ARRAY_TYPES = {float: ParameterType.PARAMETER_DOUBLE_ARRAY,
                int: ParameterType.PARAMETER_INTEGER_ARRAY,
                bool: ParameterType.PARAMETER_BOOL_ARRAY,
                str: ParameterType.PARAMETER_STRING_ARRAY}


def parameter_descriptor(spec: FieldSpec, name: str) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one flattened field: type, description, bounds,
    choices and size; read-only unless the field is ``live``."""
    is_array = spec.kind is tuple
    item = spec.item if is_array else spec.kind
    ptype = (_ARRAY_TYPES if is_array else _SCALAR_TYPES)[item]  # type: ignore[index]
    d = ParameterDescriptor(name=name, type=ptype, description=spec.description,
                            read_only=not spec.live)
    constraints = []
    if spec.range is not None:
        lo, hi = spec.range
        if not is_array and item is float:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(lo), to_value=float(hi), step=0.0)]
        elif not is_array and item is int:
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            constraints.append(f'each value in [{lo}, {hi}]')
    if is_array and spec.size is not None:
        constraints.insert(0, f'exactly {spec.size} values')
    if spec.choices is not None:
        constraints.append(f'one of {list(spec.choices)}')
    if spec.live:
        constraints.append('live: may be changed while running')
    d.additional_constraints = '; '.join(constraints)
    return d


def plain(value: Any) -> Any:
    """A parameter value as the dataclasses want it: rclpy returns arrays as
    ``array.array`` or list; they become lists of Python values."""
    if isinstance(value, list | tuple) or hasattr(value, 'typecode'):
        return list(value)
    return value


def declare_params(node: Node, dataclass_type: type, *, prefix: str = '',
                   sizes: dict[str, int] | None = None, section: str = '') -> Any:
    """Declare every field of ``dataclass_type`` (flattened with dots) on ``node`` and return
    the instance filled from the node's parameters (overrides, params files).

    :param section: the :data:`~teleop_ndob_ros.params.PER_JOINT` section: its per-joint
        arrays are accepted at any length (the node checks them against its robot with
        :func:`~teleop_ndob_ros.params.check_sizes`); ``sizes`` are the lengths their
        descriptors state.
    :raises ParamError: one message naming the key, the value and what was expected.
    """
    where = f'{node.get_name()}.'
    values: dict[str, Any] = {}
    for spec in flat_fields(dataclass_type):
        if sizes and spec.name in sizes:
            spec = dataclasses.replace(spec, size=sizes[spec.name])
        name = prefix + spec.name
        default: Any = list(spec.default) if spec.kind is tuple else spec.default
        if default == [] and spec.kind is tuple:
            # rclpy types an empty list as a byte array: declare the array type itself; a
            # value the params file does not set stays uninitialised, read as [].
            default = _ARRAY_PARAM_TYPES[spec.item]  # type: ignore[index]
        try:
            node.declare_parameter(name, default, parameter_descriptor(spec, name))
        except ParameterException as exc:
            raise ParamError(f'{where}{name}: {exc} (expected: {spec.description}'
                             f'{_expectation(spec)})') from None
        try:
            values[spec.name] = plain(node.get_parameter(name).value)
        except ParameterUninitializedException:
            values[spec.name] = []
    return from_flat(dataclass_type, values, where + prefix, free_sizes(section))


_ARRAY_PARAM_TYPES = {float: Parameter.Type.DOUBLE_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
                      bool: Parameter.Type.BOOL_ARRAY, str: Parameter.Type.STRING_ARRAY}


def _expectation(spec: FieldSpec) -> str:
    parts = [spec.kind.__name__ if spec.kind is not tuple
             else f'{spec.size} x {getattr(spec.item, "__name__", "?")}']
    if spec.range is not None:
        parts.append(f'in [{spec.range[0]}, {spec.range[1]}]')
    if spec.choices is not None:
        parts.append(f'one of {list(spec.choices)}')
    return '; ' + ', '.join(parts)


class LiveParameters(Node):
    """Live updates of the ``live`` fields of :attr:`params` (see the module docstring).

    A node with live fields calls :meth:`watch_live_params` once its parameters are
    declared, and overrides :meth:`check_live_params` and :meth:`apply_live_params`.
    """

    params: Any

    def watch_live_params(self, params_type: type) -> None:
        """Validate and apply live updates of ``params_type``'s ``live`` fields."""
        self._live_specs = {s.name: s for s in flat_fields(params_type) if s.live}
        #: rejected live updates per parameter name (out of range, or refused by the node)
        self.live_rejected: dict[str, int] = {}
        if self._live_specs:
            self.add_pre_set_parameters_callback(self._screen_parameters)
            self.add_on_set_parameters_callback(self._on_set_parameters)
            self.add_post_set_parameters_callback(self._on_parameters_set)

    def _count_rejected(self, names: Any, message: str) -> None:
        for name in names:
            self.live_rejected[name] = self.live_rejected.get(name, 0) + 1
        self.get_logger().warning(f'rejected live update: {message}')  # type: ignore[no-untyped-call]

    def _screen_parameters(self, params: list[Parameter]) -> list[Parameter]:
        # rclpy applies the descriptors' ranges before the on_set callbacks, so a value out
        # of range never reaches _on_set_parameters: name it and count it here (rclpy then
        # refuses it with its own reason); the list passes unchanged.
        for p in params:
            spec = self._live_specs.get(p.name)
            if spec is None:
                continue
            try:
                check_value(spec, plain(p.value), f'{self.get_name()}.')
            except ParamError as exc:
                self._count_rejected((p.name,), str(exc))
        return params

    def _live_values(self, params: list[Parameter]) -> dict[str, Any]:
        return {p.name: plain(p.value) for p in params if p.name in self._live_specs}

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        live = self._live_values(params)
        if not live:
            return SetParametersResult(successful=True)
        try:
            self.check_live_params(live)
        except (CoreError, ParamError, BadInputError) as exc:
            self._count_rejected(live, f'{live}: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        except Exception as exc:
            return SetParametersResult(successful=False,
                                       reason=f'{type(exc).__name__}: {exc}')
        return SetParametersResult(successful=True)

    def _on_parameters_set(self, params: list[Parameter]) -> None:
        live = self._live_values(params)
        if not live:
            return
        log = self.get_logger()  # type: ignore[no-untyped-call]
        try:
            self.apply_live_params(live)
        except Exception as exc:  # checked before: only a bug gets here; never raise
            log.error(f'live update {live} was accepted but not applied: '
                      f'{type(exc).__name__}: {exc}')
            return
        # dotted names (nested dataclasses) and scalars too, not only top-level arrays
        self.params = apply_flat(
            self.params, {k: tuple(v) if isinstance(v, list) else v for k, v in live.items()})
        log.info(f'live update accepted: {live}')

    def check_live_params(self, values: dict[str, Any]) -> None:
        """Validate live values (name -> list) without applying them; raise a CoreError or
        ParamError naming the value to reject them all."""
        raise ParamError(f'{self.get_name()}: no live parameters')

    def apply_live_params(self, values: dict[str, Any]) -> None:
        """Apply live values that :meth:`check_live_params` accepted."""
