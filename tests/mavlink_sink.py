"""Test helper: a byte sink for a pymavlink ``MAVLink`` encoder (collects each frame written)."""

from __future__ import annotations


class Sink:
    def __init__(self) -> None:
        self.out: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.out.append(data)
