"""Which slider triples a sampling run decides: a grid of the stroke box or seeded random samples.

Strokes in mm. A sample depends on its index only, not on how the run is cut
into chunks, so a resumed or re-chunked run decides the same triples.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.model.params import Params

_MM = 1e-3
#: Most samples one run may have. A sample takes about 400 bytes in the
#: chunk files and all of them are loaded at once to summarize the run, so
#: the cap is some 40 GB of chunks (a grid step of 1100 / 464 = 2.4 mm).
MAX_SAMPLES = 100_000_000
#: Most grid cells per slider: MAX_PER_AXIS ** 3 <= MAX_SAMPLES.
MAX_PER_AXIS = 464
#: Random samples are drawn in blocks of this many, one random stream per
#: block, so that a sample depends on its index and not on the chunk size
#: (4096, the default chunk size, keeps the samples of earlier runs).
RANDOM_BLOCK = 4096


@dataclass(frozen=True)
class Plan:
    """Which slider triples to sample.

    Attributes:
        mode: ``"grid"`` (cell centres, ``n_per_axis`` per slider) or ``"random"``.
        samples: total number of samples.
        n_per_axis: grid cells per slider (0 for random plans).
        step_mm: grid cell size actually used, mm (the stroke divided evenly).
        seed: random seed (random mode), a non-negative integer.
        chunk_size: samples per chunk.
        rho_min: lower end of the stroke, mm.
        rho_max: upper end of the stroke, mm.
    """

    mode: str
    samples: int
    n_per_axis: int
    step_mm: float
    seed: int
    chunk_size: int
    rho_min: float
    rho_max: float

    @classmethod
    def make(
        cls, p: Params, step_mm: float | None = None, samples: int | None = None, seed: int = 0, chunk_size: int = 4096
    ) -> Plan:
        """A grid plan or a random one; exactly one of ``step_mm`` and ``samples``.

        Args:
            p: the model (its stroke).
            step_mm: grid cell size, mm, rounded down so the cells tile the stroke.
            samples: number of seeded uniform random samples (at least 2, so
                that the volumes have a standard error).
            seed: random seed, >= 0 (checked for both kinds of plan).
            chunk_size: samples per chunk file.

        Raises:
            InputError: an argument out of range, naming it (``step_mm``,
                ``samples``, ``seed``, ``chunk_size``); at most
                :data:`MAX_SAMPLES` samples.
        """
        span = p.rho_max - p.rho_min
        if (step_mm is None) == (samples is None):
            raise InputError("give exactly one", parameter=("step_mm", "samples"), value=(step_mm, samples))
        if not 1 <= chunk_size <= MAX_SAMPLES:
            raise InputError(
                f"expected a count from 1 to {MAX_SAMPLES:.0e}, got {chunk_size}",
                parameter="chunk_size",
                value=chunk_size,
            )
        if not seed >= 0:
            raise InputError(f"expected a non-negative integer, got {seed}", parameter="seed", value=seed)
        if step_mm is not None:
            if not (step_mm > 0 and math.isfinite(step_mm)):
                raise InputError(
                    f"expected a positive length in mm, got {step_mm:g}", parameter="step_mm", value=step_mm
                )
            per_axis = span / step_mm
            if not per_axis - 1e-9 <= MAX_PER_AXIS:
                raise InputError(
                    f"{step_mm:g} mm is too fine: at most {MAX_PER_AXIS} cells per slider "
                    f"({MAX_PER_AXIS**3:.3g} samples), a step of at least "
                    f"{span / MAX_PER_AXIS:.3f} mm",
                    parameter="step_mm",
                    value=step_mm,
                )
            n = max(1, math.ceil(per_axis - 1e-9))
            return cls("grid", n**3, n, span / n, 0, int(chunk_size), p.rho_min, p.rho_max)
        if not 2 <= samples <= MAX_SAMPLES:  # two at least, for the volume's standard error
            raise InputError(
                f"expected a count from 2 to {MAX_SAMPLES:.0e}, got {samples}", parameter="samples", value=samples
            )
        return cls("random", int(samples), 0, math.nan, int(seed), int(chunk_size), p.rho_min, p.rho_max)

    @property
    def n_chunks(self) -> int:
        """Number of chunk files."""
        return -(-self.samples // self.chunk_size)

    @property
    def weight_m3(self) -> float:
        """Each sample's share of the stroke box, m^3 of slider space."""
        return ((self.rho_max - self.rho_min) * _MM) ** 3 / self.samples

    def chunk_indices(self, c: int) -> np.ndarray:
        """Global sample indices (n,) of chunk ``c``."""
        lo = c * self.chunk_size
        return np.arange(lo, min(lo + self.chunk_size, self.samples))

    def rho_at(self, idx) -> np.ndarray:
        """Slider triples (n, 3), mm, of the samples of global indices ``idx`` (n,).

        A sample depends on its index only (not on the chunks): grid cell
        centres in C order, or random samples drawn per block of
        :data:`RANDOM_BLOCK` from a stream seeded by (seed, block).
        """
        idx = np.asarray(idx, dtype=np.int64)
        if self.mode == "grid":
            ijk = np.stack(np.unravel_index(idx, (self.n_per_axis,) * 3), axis=1)
            return self.rho_min + (ijk + 0.5) * self.step_mm
        rho = np.empty((len(idx), 3))
        block = idx // RANDOM_BLOCK
        for b in np.unique(block):
            size = min(RANDOM_BLOCK, self.samples - int(b) * RANDOM_BLOCK)
            draws = np.random.default_rng([self.seed, int(b)]).uniform(self.rho_min, self.rho_max, (size, 3))
            mine = block == b
            rho[mine] = draws[idx[mine] - int(b) * RANDOM_BLOCK]
        return rho

    def chunk(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Global sample indices (n,) and slider triples (n, 3), mm, of chunk ``c``."""
        idx = self.chunk_indices(c)
        return idx, self.rho_at(idx)

    def describe(self) -> dict:
        """The plan as written in run.json and summary.json."""
        d = asdict(self)
        if self.mode == "random":
            d.pop("step_mm")
            d.pop("n_per_axis")
        return d
