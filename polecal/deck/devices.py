"""The Devices screen: per device connection, protocol, ID/firmware, rates, errors, clock state."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Header, Static

from acq.recorder import RecorderStatus

COLUMNS = ("device", "state", "protocol", "ID / firmware", "rate Hz", "samples", "bad cks", "skipped",
           "clock", "ppm", "reconn")


def device_row(spec, status: RecorderStatus | None) -> tuple:
    """One table row (rich markup): a disconnected device reads red, a connected one green."""
    if status is None:
        return (spec.name, "[yellow]idle[/]", spec.options.get("protocol", "?"), "", "", "", "", "", "", "", "")
    info = status.info
    ident = " ".join(str(info[k]) for k in ("id_model_name", "id_serial_number") if info.get(k))
    if info.get("firmware"):
        ident += f" fw {info['firmware']}"
    state = "[b green]connected[/]" if status.connected else "[b red]DISCONNECTED[/]"
    return (spec.name, state, str(info.get("protocol", spec.options.get("protocol", "?"))), ident or "—",
            f"{status.rate_hz:.1f}", str(status.samples), str(status.bad_checksums), str(status.skipped_bytes),
            status.clock_state, f"{status.skew_ppm:+.0f}", str(status.reconnects))


class DevicesScreen(Screen):
    """Live device table, refreshed twice a second."""

    BINDINGS = [("r", "reconnect", "Reconnect")]

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="log-state")
        yield DataTable(id="devices", cursor_type="row", zebra_stripes=True)
        yield Static(id="device-note")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        table = self.query_one(DataTable)
        for col in COLUMNS:
            table.add_column(col, key=col)
        for spec in self.app.session.specs:
            table.add_row(*device_row(spec, None), key=spec.name)
        self.set_interval(0.5, self.refresh_status)

    def refresh_status(self) -> None:
        session = self.app.session
        table = self.query_one(DataTable)
        statuses = {s.name: s for s in session.statuses()} if session.logging else {}
        for spec in session.specs:
            for col, value in zip(COLUMNS, device_row(spec, statuses.get(spec.name)), strict=True):
                table.update_cell(spec.name, col, value)
        down = [n for n, s in statuses.items() if not s.connected]
        self.set_class(bool(down), "device-down")
        log = f"logging → {session.paths[-1]}" if session.logging else "[yellow]not logging[/] (l starts)"
        if session.error:
            log += f"  [red]{session.error}[/]"
        self.query_one("#log-state", Static).update(log)
        self.query_one("#device-note", Static).update(
            f"[b red]{', '.join(down)} disconnected — reconnecting[/]" if down else "")

    def action_reconnect(self) -> None:
        table = self.query_one(DataTable)
        name = self.app.session.specs[table.cursor_row].name
        if self.app.session.reconnect(name):
            self.notify(f"{name}: reconnecting now")
        else:
            self.notify("not logging: press l")
