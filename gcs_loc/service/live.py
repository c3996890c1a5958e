"""The operator's live terminal view (rich), and a silent one for ``--quiet``."""

from __future__ import annotations

import math
from typing import Any, Protocol

from gcs_loc.link.base import COPTER_MODES

__all__ = ["LiveView", "NullView", "RichLiveView", "PrintView"]


class LiveView(Protocol):
    """What the service tells the operator: one line per event, one update per tick."""

    def say(self, text: str) -> None: ...

    def tick(self, info: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


class NullView:
    """Shows nothing (``--quiet``); keeps the messages for tests and the final report."""

    def __init__(self) -> None:
        self.messages: list[str] = []
        self.ticks: list[dict[str, Any]] = []

    def say(self, text: str) -> None:
        self.messages.append(text)

    def tick(self, info: dict[str, Any]) -> None:
        self.ticks.append(info)

    def close(self) -> None:
        return None


def _tick_of(info: dict[str, Any]) -> str:
    """``tick N/TOTAL``, or ``tick N`` when the total is not known (a replay)."""
    total = info.get("ticks")
    return f"tick {info['tick']}/{total}" if total else f"tick {info['tick']}"


def _fmt(v: float, unit: str = "m", digits: int = 1) -> str:
    return f"{v:.{digits}f} {unit}" if isinstance(v, float | int) and math.isfinite(v) else "—"


class PrintView(NullView):
    """One line per tick and per message on stderr (for logs and non-terminals)."""

    def __init__(self, console: Any = None) -> None:
        super().__init__()
        from rich.console import Console

        self.console = console or Console(stderr=True)

    def say(self, text: str) -> None:
        super().say(text)
        self.console.print(f"[dim]·[/dim] {text}")

    def tick(self, info: dict[str, Any]) -> None:
        super().tick(info)
        est = info["est_m"]
        est_s = f"({est[0]:.0f}, {est[1]:.0f})" if all(map(math.isfinite, est)) else "—"
        self.console.print(
            f"{_tick_of(info)}  t={info['t_s']:.0f} s  est {est_s}  "
            f"err {_fmt(info['err_m'])}  plan {_fmt(info['plan_ms'], 'ms', 0)}  {info['mode']}"
        )


class RichLiveView(NullView):
    """A live table: tick, estimate, error when known, each drone's state and link, plan time."""

    def __init__(self, title: str, console: Any = None) -> None:
        super().__init__()
        from rich.console import Console
        from rich.live import Live

        self.title = title
        self.console = console or Console(stderr=True)
        self._live = Live(self._render(None), console=self.console, auto_refresh=False,
                          transient=False)
        self._live.start()

    def _render(self, info: dict[str, Any] | None) -> Any:
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        head = Table.grid(padding=(0, 2))
        if info is None:
            head.add_row(Text(self.title, style="bold"), "pre-flight")
        else:
            est = info["est_m"]
            est_s = f"({est[0]:.0f}, {est[1]:.0f}) m" if all(map(math.isfinite, est)) else "—"
            head.add_row(
                Text(self.title, style="bold"),
                _tick_of(info), f"t = {info['t_s']:.0f} s",
                f"estimate {est_s}", f"error {_fmt(info['err_m'])}",
                f"bound {_fmt(info['crlb_rmse_m'])}", f"plan {_fmt(info['plan_ms'], 'ms', 0)}",
                f"mode {info['mode'] or '—'}",
            )
        table = Table(expand=False)
        for col in ("drone", "link", "mode", "armed", "alt", "speed"):
            table.add_column(col)
        for sysid, st in (info or {}).get("drones", []):
            speed = math.hypot(st.vn_mps, st.ve_mps) if math.isfinite(st.vn_mps) else math.nan
            table.add_row(
                str(sysid), "[red]lost[/red]" if st.lost else "[green]ok[/green]",
                COPTER_MODES.get(st.custom_mode, str(st.custom_mode)), "yes" if st.armed else "no",
                _fmt(st.relative_alt_m, "m", 0), _fmt(speed, "m/s", 1),
            )
        lines = [Text(m, style="dim") for m in self.messages[-4:]]
        return Group(head, table, *lines)

    def say(self, text: str) -> None:
        super().say(text)
        self._live.update(self._render(self.ticks[-1] if self.ticks else None), refresh=True)

    def tick(self, info: dict[str, Any]) -> None:
        super().tick(info)
        self._live.update(self._render(info), refresh=True)

    def close(self) -> None:
        self._live.stop()
