"""Controls generated from the tracker's parameter tree, applied live to the running tracker.

Each field of TrackerParams becomes one control, in folders that follow the tree: a slider where
the field has a range (labelled with its unit, its help text as the hint), a checkbox for a flag,
a dropdown for choices, a number box for PreprocessParams' numbers (they carry no metadata; their
step is a hundredth of the default's order, so 4.5 m or 0.4 m can be typed) and a vector for its
3-vectors. A change goes through `TrackerParams.replace_path`, so the tree's own checks decide what
is valid.

What a person types into a browser is judged once the typing pauses (`COMMIT_PAUSE_S`), not per
keystroke: the page sends every keystroke, and "5" of a "500" meant for a slider from 100 would
be refused and the box reset under the typist's fingers. A refused typed value stays in its box,
the control's label is marked and its hint says why, besides the message under the controls and
a notification. A value set from the server's side (code, tests) is judged at once and, if
refused, put back.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import typing
from collections.abc import Callable, Iterator
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import viser

from tracker.params import TrackerParams


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One parameter: its dotted path, its dataclass field and its type."""

    path: str
    field: dataclasses.Field
    hint: Any


def walk(cls: type, prefix: str = "") -> Iterator[tuple[str, list[Leaf]]]:
    """(group path, leaves) for a parameter dataclass and each nested group, depth first."""
    hints = typing.get_type_hints(cls)
    leaves, groups = [], []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            groups.append((f"{prefix}{f.name}", hints[f.name]))
        else:
            leaves.append(Leaf(f"{prefix}{f.name}", f, hints[f.name]))
    yield prefix.rstrip("."), leaves
    for path, sub in groups:
        yield from walk(sub, path + ".")


def value_at(params: TrackerParams, path: str) -> Any:
    node: Any = params
    for key in path.split("."):
        node = getattr(node, key)
    return node


COMMIT_PAUSE_S = 0.8  # a typed value is judged once no keystroke came for this long
REFUSED_MARK = "⚠ "


def number_step(default: float) -> float:
    """A number box's step: a hundredth of the default's order of magnitude (0.01 for 1-10)."""
    if default == 0:
        return 0.01
    return 10.0 ** (math.floor(math.log10(abs(default))) - 2)


def slider_step(lo: float, hi: float, default: float, integer: bool) -> float:
    """A round step that gives a few hundred positions and still hits the default exactly."""
    if integer:
        return 1
    step = 10.0 ** math.floor(math.log10((hi - lo) / 500.0))
    while step > 1e-6 and abs(round(default / step) * step - default) > step * 1e-6:
        step /= 10.0
    return step


class ParamControls:
    """The "Parameters" folder: one control per parameter plus reset, save and load."""

    def __init__(self, server: viser.ViserServer, get: Callable[[], TrackerParams],
                 apply: Callable[[TrackerParams], None], save_dir: Path) -> None:
        self._get, self._apply, self._save_dir = get, apply, save_dir
        self._lock = threading.RLock()
        self.controls: dict[str, viser.GuiInputHandle] = {}
        self._timers: dict[str, threading.Timer] = {}
        self._marked: dict[str, tuple[str, str | None]] = {}  # refused: the label and hint before
        gui = server.gui
        with gui.add_folder("Parameters", expand_by_default=False):
            self.message = gui.add_markdown("")
            self.reset_button = gui.add_button("Reset to defaults", icon=viser.Icon.REFRESH)
            self.save_button = gui.add_button("Save parameters JSON", icon=viser.Icon.DEVICE_FLOPPY)
            self.load_button = gui.add_upload_button(
                "Load parameters JSON", icon=viser.Icon.UPLOAD, mime_type="application/json"
            )
            params = get()
            folders: dict[str, Any] = {}
            for group, leaves in walk(TrackerParams):
                if group:
                    parent = folders.get(group.rpartition(".")[0])
                    with parent if parent is not None else nullcontext():
                        folders[group] = gui.add_folder(group.rpartition(".")[2], expand_by_default=False)
                with folders[group] if group else nullcontext():
                    for leaf in leaves:
                        handle = self._add(gui, leaf, value_at(params, leaf.path))
                        if handle is not None:
                            self.controls[leaf.path] = handle
                            handle.on_update(self._on_change(leaf.path))
        self.reset_button.on_click(lambda _: self.load(TrackerParams(), "defaults"))
        self.save_button.on_click(self._save)
        self.load_button.on_upload(self._upload)

    # --- building -------------------------------------------------------------------------

    @staticmethod
    def _add(gui: viser.GuiApi, leaf: Leaf, value: Any) -> viser.GuiInputHandle | None:
        meta = leaf.field.metadata
        name = leaf.path.rpartition(".")[2]
        unit = meta.get("unit", "")
        label = f"{name} ({unit})" if unit else name
        lo, hi = meta.get("range", (None, None))
        help_text = meta.get("help", "")
        hint = help_text + (f" [{lo} to {hi}{' ' + unit if unit else ''}]" if lo is not None else "")
        hint = hint or None
        if leaf.hint is bool:
            return gui.add_checkbox(label, value, hint=hint)
        if meta.get("choices"):
            return gui.add_dropdown(label, meta["choices"], initial_value=value, hint=hint)
        if leaf.hint in (int, float):
            integer = leaf.hint is int
            if lo is not None and hi is not None:
                return gui.add_slider(label, min=lo, max=hi, step=slider_step(lo, hi, value, integer),
                                      initial_value=value, hint=hint)  # fmt: skip
            return gui.add_number(label, value, min=0 if value >= 0 else None,
                                  step=1 if integer else number_step(value), hint=hint)  # fmt: skip
        if isinstance(value, tuple) and len(value) == 3:
            return gui.add_vector3(label, value, hint=hint)
        if leaf.hint is str:
            return gui.add_text(label, value, hint=hint)
        return None

    # --- changes ----------------------------------------------------------------------------

    def _on_change(self, path: str) -> Callable[[viser.GuiEvent], None]:
        def changed(event: viser.GuiEvent) -> None:
            clicked = isinstance(self.controls[path], (viser.GuiCheckboxHandle, viser.GuiDropdownHandle))
            if event.client is None or clicked:  # set by code, or a click: nothing is typed
                self._judge(path, event.client, typed=False)
                return
            with self._lock:  # each keystroke starts the pause again; the last value is judged
                waiting = self._timers.pop(path, None)
                if waiting is not None:
                    waiting.cancel()
                timer = threading.Timer(COMMIT_PAUSE_S, self._judge, args=(path, event.client, True))
                timer.daemon = True
                self._timers[path] = timer
                timer.start()

        return changed

    def _judge(self, path: str, client: viser.ClientHandle | None, typed: bool) -> None:
        """Apply the control's value, or refuse it: a typed one stays in view with its control
        marked, one set from the server's side is put back."""
        handle = self.controls[path]
        with self._lock:  # two controls changed at once must not drop one of the changes
            self._timers.pop(path, None)
            params = self._get()
            current = value_at(params, path)
            if handle.value == current:
                self._unmark(path)
                return  # our own write-back, or nothing new
            try:
                new = params.replace_path(path, handle.value)
            except (ValueError, KeyError, TypeError) as exc:
                self.refuse(f"`{path}` = {handle.value!r} refused: {exc}", client)
                if typed:
                    self._mark(path, f"refused: {exc}")
                else:
                    handle.value = current
                return
            self._unmark(path)
            self.message.content = ""
            self._apply(new)

    def _mark(self, path: str, reason: str) -> None:
        handle = self.controls[path]
        if path not in self._marked:
            self._marked[path] = (handle.label, handle.hint)
        handle.label = REFUSED_MARK + self._marked[path][0]
        handle.hint = reason

    def _unmark(self, path: str) -> None:
        if path in self._marked:
            handle = self.controls[path]
            handle.label, handle.hint = self._marked.pop(path)

    def refuse(self, text: str, client: viser.ClientHandle | None) -> None:
        """Show why a value was not taken, under the controls and to the client that sent it."""
        self.message.content = f"**⚠ {text}**"
        if client is not None:
            client.add_notification("Value refused", text, color="red", auto_close_seconds=8.0)

    def show(self, params: TrackerParams) -> None:
        """Set every control to `params` (already applied, so the callbacks see no change)."""
        for path, handle in self.controls.items():
            handle.value = value_at(params, path)
            self._unmark(path)

    def load(self, params: TrackerParams, source: str) -> None:
        """Apply a whole parameter set (defaults or a file) and show it."""
        self._apply(params)
        self.show(params)
        self.message.content = f"parameters loaded from {source}"

    def _save(self, event: viser.GuiEvent) -> None:
        text = self._get().to_json()
        self._save_dir.mkdir(parents=True, exist_ok=True)
        path = self._save_dir / "params.json"
        path.write_text(text + "\n")
        self.message.content = f"saved to `{path}`"
        if event.client is not None:
            event.client.send_file_download("params.json", text.encode())

    def _upload(self, event: viser.GuiEvent) -> None:
        upload = self.load_button.value
        self.load_json(upload.content, upload.name, event.client)

    def load_json(self, content: bytes, name: str, client: viser.ClientHandle | None) -> bool:
        """Apply a parameter file's content; a bad file is refused with the reason shown."""
        try:
            params = TrackerParams.from_json(content.decode("utf-8", errors="replace"))
        except ValueError as exc:
            self.refuse(f"{name} refused: {exc}", client)
            return False
        self.load(params, f"`{name}`")
        return True
