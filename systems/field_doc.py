"""How a configuration field documents itself: its unit, allowed values and meaning in the
field's ``metadata``, which the scenario reference (``limb-mpc schema``, docs/scenarios.md)
prints. It lives here, below every configuration dataclass, so that the settings of systems/
and the scenario schema built from them document their keys the same way."""

__all__ = ["doc"]


def doc(unit: str, allowed: str, meaning: str) -> dict:
    """A field's metadata: ``field(default=..., metadata=doc("s", "> 0", "the period"))``."""
    return {"doc": (unit, allowed, meaning)}
