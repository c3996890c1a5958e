"""The parameter microservice: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET -> PARAM_VALUE.

Values travel as floats (ArduPilot's "C cast" encoding, see :mod:`sitl_sim.params`); a set out of
range is ignored by the store; either way the autopilot re-applies the parameters and the value
now held is sent back. An unknown
name in PARAM_SET is answered with a STATUSTEXT warning, an unknown read is ignored.
"""

from __future__ import annotations

from sitl_sim.services.base import Handlers, World, param_name, statustext

__all__ = ["Parameters"]


class Parameters:
    """The parameters of one vehicle (``World.params``)."""

    def __init__(self, world: World):
        self.w = world

    def handlers(self) -> Handlers:
        return {
            "PARAM_REQUEST_LIST": self._on_param_list,
            "PARAM_REQUEST_READ": self._on_param_read,
            "PARAM_SET": self._on_param_set,
        }

    def _param_value(self, name: str) -> None:
        params = self.w.params
        self.w.send(self.w.tx.param_value_encode(name.encode(), float(params[name]),
                                                 params.type_of(name), len(params),
                                                 params.index(name)))

    def _on_param_list(self, m) -> None:
        for name, _ in self.w.params.items():
            self._param_value(name)

    def _on_param_read(self, m) -> None:
        params = self.w.params
        if m.param_index >= 0:
            if m.param_index >= len(params):
                return
            name = params.name_at(m.param_index)
        else:
            name = param_name(m.param_id)
        if name in params:
            self._param_value(name)

    def _on_param_set(self, m) -> None:
        name = param_name(m.param_id)
        if name not in self.w.params:
            statustext(self.w, f"Unknown parameter {name}", 4)
            return
        self.w.params.set(name, float(m.param_value))
        self.w.ap.apply_params()
        self._param_value(name)
