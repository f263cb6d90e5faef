"""Guidance.step: ties model, reference, obstacles, QP and attitude together (being written)."""

from __future__ import annotations


class Guidance:
    def __init__(self, *args: object, **kwargs: object) -> None:
        raise NotImplementedError("Guidance is not implemented yet")
