"""The anytime loop's step damping (CONTRACT.md §4, model.json `anytime.damping`)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Damping:
    """Steps `0 .. after-1` make their whole change; step `after + k` makes `rate**(k + 1)` of
    it, to the disparity and to the hidden states alike (the convex upsampling's mask comes
    from the hidden state: damping the disparity alone left most of the drift), so that
    the answer settles past the iterations the model improves in (its changes keep a bias there
    that adds up: the guided answers drifted past t = 8 without it)."""

    after: int
    rate: float

    def __post_init__(self) -> None:
        if self.after < 1 or not 0.0 <= self.rate < 1.0:
            raise ValueError(f"damping needs after >= 1 and 0 <= rate < 1, got {self}")

    def scale(self, step: int) -> float:
        """The share of step `step`'s increment (0-based) that is added."""
        return 1.0 if step < self.after else self.rate ** (step - self.after + 1)

    @classmethod
    def parse(cls, text: str) -> "Damping":
        """`AFTER:RATE`, e.g. `8:0.7`."""
        after, rate = text.split(":")
        return cls(int(after), float(rate))

    def to_json(self) -> dict:
        return {"after": self.after, "rate": self.rate}
