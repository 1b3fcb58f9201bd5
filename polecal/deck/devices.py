"""The Devices screen: per device connection, protocol, ID/firmware (link table), rates, errors, clock state
(stream table)."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Header, Static

from acq.recorder import RecorderStatus

LINK_COLUMNS = ("device", "state", "protocol", "reconnects", "ID / firmware")
STREAM_COLUMNS = ("device", "rate Hz", "samples", "bad cks", "skipped B", "clock", "skew ppm")
FIXED_WIDTHS = {"state": len("DISCONNECTED"), "clock": len("reanchored")}
"""Columns whose words come from a fixed set, sized for the longest (the others grow with their content)."""


def link_row(spec, status: RecorderStatus | None) -> tuple:
    """The link table's row (rich markup; reconnects since logging started): a disconnected device
    reads red, a connected one green."""
    if status is None:
        return (spec.name, "[yellow]idle[/]", spec.options.get("protocol", "?"), "", "")
    info = status.info
    ident = " ".join(str(info[k]) for k in ("id_model_name", "id_serial_number") if info.get(k))
    if info.get("firmware"):
        ident += f" fw {info['firmware']}"
    state = "[b green]connected[/]" if status.connected else "[b red]DISCONNECTED[/]"
    return (spec.name, state, str(info.get("protocol", spec.options.get("protocol", "?"))), str(status.reconnects),
            ident or "—")


def stream_row(spec, status: RecorderStatus | None) -> tuple:
    """The stream table's row: rate (Hz), samples, bad checksums, skipped bytes, clock state, skew (ppm)."""
    if status is None:
        return (spec.name, "", "", "", "", "", "")
    return (spec.name, f"{status.rate_hz:.1f}", str(status.samples), str(status.bad_checksums),
            str(status.skipped_bytes), status.clock_state, f"{status.skew_ppm:+.0f}")


TABLES = (("devices", LINK_COLUMNS, link_row), ("streams", STREAM_COLUMNS, stream_row))
"""The two tables (id, columns, row builder): split so every column fits 80 columns whole."""


class DevicesScreen(Screen):
    """Live device table, refreshed twice a second."""

    BINDINGS = [("r", "reconnect", "Reconnect")]

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="log-state")
        yield DataTable(id="devices", cursor_type="row", zebra_stripes=True)
        yield DataTable(id="streams", cursor_type="none", zebra_stripes=True)
        yield Static(id="device-note")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        for table_id, columns, row in TABLES:
            table = self.query_one(f"#{table_id}", DataTable)
            for col in columns:
                table.add_column(col, key=col, width=FIXED_WIDTHS.get(col))
            for spec in self.app.session.specs:
                table.add_row(*row(spec, None), key=spec.name)
        self.set_interval(0.5, self.refresh_status)

    def refresh_status(self) -> None:
        session = self.app.session
        statuses = {s.name: s for s in session.statuses()} if session.logging else {}
        for table_id, columns, row in TABLES:
            table = self.query_one(f"#{table_id}", DataTable)
            for spec in session.specs:
                for col, value in zip(columns, row(spec, statuses.get(spec.name)), strict=True):
                    table.update_cell(spec.name, col, value, update_width=col not in FIXED_WIDTHS)
        down = [n for n, s in statuses.items() if not s.connected]
        self.set_class(bool(down), "device-down")
        log = f"logging → {session.paths[-1]}" if session.logging else "[yellow]not logging[/] (l starts)"
        if session.error:
            log += f"  [red]{session.error}[/]"
        self.query_one("#log-state", Static).update(log)
        self.query_one("#device-note", Static).update(
            f"[b red]{', '.join(down)} disconnected — reconnecting[/]" if down else "")

    def action_reconnect(self) -> None:
        table = self.query_one("#devices", DataTable)
        name = self.app.session.specs[table.cursor_row].name
        if self.app.session.reconnect(name):
            self.notify(f"{name}: reconnecting now")
        else:
            self.notify("not logging: press l")
