"""The Devices screen: per device connection, protocol, ID/firmware (link table), rates, errors, clock state
(stream table), and the logger's port-check lines.

A port that gives no valid frame is checked by the logger (:mod:`acq.device.port_probe`): its state then
says why (``WRONG DEVICE``, ``WRONG BAUD?``, ``NO BYTE``, ``NO FRAME``), its ID column what is on
the port (e.g. ``PHINS NMEA``), and the line below the tables the likely cause and the fix, as
``polecal log`` prints them (e.g. "… is on this port, not the GX3 — are --gx3 and --phins
swapped?").
"""

from __future__ import annotations

from rich.markup import escape
from textual.app import ComposeResult
from textual.screen import Screen
from textual.widgets import DataTable, Footer, Header, Static

from acq.device.port_probe import Finding
from acq.record.recorder import RecorderStatus

LINK_COLUMNS = ("device", "state", "protocol", "reconnects", "ID / firmware")
STREAM_COLUMNS = ("device", "rate Hz", "samples", "bad cks", "skipped B", "clock", "skew ppm")
FIXED_WIDTHS = {"state": len("DISCONNECTED"), "clock": len("reanchored")}
"""Columns whose words come from a fixed set, sized for the longest (the others grow with their content)."""


def check_state(finding: Finding) -> str:
    """The state word of a port whose check found ``finding`` (not its own device's frames)."""
    if finding.protocol is not None:
        return "WRONG DEVICE"
    if finding.garbage:
        return "WRONG BAUD?"
    return "NO BYTE" if finding.n_bytes == 0 else "NO FRAME"


def on_port(finding: Finding) -> str:
    """What the port check found on the port, in a few words (the notice line says the rest)."""
    if finding.protocol is not None:
        return finding.protocol.label
    if finding.garbage:
        return f"{finding.n_bytes} B, no known protocol"
    return "—" if finding.n_bytes == 0 else f"{finding.n_bytes} B, too few to tell"


def _protocol(spec) -> str:
    """The protocol the device is read in (the ADV speaks only Nortek's)."""
    return spec.options.get("protocol") or ("nortek" if spec.kind == "adv" else "?")


def link_row(spec, status: RecorderStatus | None, finding: Finding | None = None) -> tuple:
    """The link table's row (rich markup; reconnects since logging started): a disconnected device,
    or one whose port check found no frame of its own (``finding``), reads red — its ID column then
    says what is on the port; a device with valid frames reads green, one still waiting for its
    first frame yellow."""
    if status is None:
        return (spec.name, "[yellow]idle[/]", _protocol(spec), "", "")
    info = status.info
    ident = " ".join(str(info[k]) for k in ("id_model_name", "id_serial_number") if info.get(k))
    if info.get("firmware"):
        ident += f" fw {info['firmware']}"
    if not status.connected:
        state = "[b red]DISCONNECTED[/]" if status.connects else "[yellow]connecting[/]"
    elif finding is not None:
        state, ident = f"[b red]{check_state(finding)}[/]", f"[red]{on_port(finding)}[/]"
    else:
        state = "[b green]connected[/]" if status.valid_frames else "[yellow]connected[/]"
    return (spec.name, state, str(info.get("protocol") or _protocol(spec)), str(status.reconnects), ident or "—")


def stream_row(spec, status: RecorderStatus | None) -> tuple:
    """The stream table's row: rate (Hz), samples, bad checksums, skipped bytes, clock state, skew (ppm)."""
    if status is None:
        return (spec.name, "", "", "", "", "", "")
    return (spec.name, f"{status.rate_hz:.1f}", str(status.samples), str(status.bad_checksums),
            str(status.skipped_bytes), status.clock_state, f"{status.skew_ppm:+.0f}")


def notice_lines(notes: dict) -> str:
    """The port-check lines (:class:`polecal.deck.session.PortNotice` per device) as markup: a
    finding in red with its fix, a port that came good in green."""
    lines = []
    for note in notes.values():
        if note.good:
            lines.append(f"[green]{escape(note.text)}[/]")
            continue
        lines.append(f"[b red]![/] {escape(note.text)}")
        if note.fix:
            lines.append(f"  [yellow]{escape(note.fix_text())}[/]")
    return "\n".join(lines)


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
        yield Static(id="port-notes")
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
        findings = session.port_findings()
        for spec in session.specs:
            status = statuses.get(spec.name)
            rows = {"devices": link_row(spec, status, findings.get(spec.name)), "streams": stream_row(spec, status)}
            for table_id, columns, _ in TABLES:
                table = self.query_one(f"#{table_id}", DataTable)
                for col, value in zip(columns, rows[table_id], strict=True):
                    table.update_cell(spec.name, col, value, update_width=col not in FIXED_WIDTHS)
        self.query_one("#port-notes", Static).update(notice_lines(session.port_notes()) if session.logging else "")
        down = [n for n, s in statuses.items() if not s.connected and s.connects]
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
