"""Batch-size and iteration growth (Section VI-B; Algorithm 1 line 27)."""

from __future__ import annotations


def growth_schedule(
    buffer_fill: int, capacity: int, base_iterations: int, base_batch_size: int, enabled: bool = True
) -> tuple[float, int, int]:
    """rho = 1 + B/M, K = rho * K0 and N = rho * N0, rounded down (recomputed once per round).

    With growth disabled (levels L1-L4) rho is 1. Returns (rho, K, N).
    """
    if not 0 <= buffer_fill <= capacity:
        raise ValueError(f"buffer fill {buffer_fill} outside [0, {capacity}]")
    rho = 1.0 + buffer_fill / capacity if enabled else 1.0
    return rho, int(rho * base_iterations), int(rho * base_batch_size)
