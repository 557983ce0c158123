"""Draws per runner call per backend (``omnijax.chunks``), with stand-in devices: no GPU needed."""
import jax
import pytest

from omnijax import chunks, perturbations, setup


class Device:
    """A stand-in for a jax Device: its platform and what its allocator reports."""

    def __init__(self, platform="gpu", stats=None, fails=False):
        self.platform, self._stats, self._fails = platform, stats, fails

    def memory_stats(self):
        if self._fails:
            raise NotImplementedError("memory_stats")
        return self._stats


GiB = 1 << 30


@pytest.fixture(scope="module")
def cell():
    kinds = list(perturbations.NAMES)
    sim = setup.make_sim("hedral", "smc", duration=0.5, eval_start=0.1,
                         max_delay=perturbations.max_delay_steps(kinds, 1e-3), sequences=True)
    return sim, setup.make_inputs(sim, "m3", perturbations_spec=kinds)


def test_per_device_fits_the_memory_fraction():
    """The largest power of two of draws whose bytes fit MEMORY_FRACTION of the free memory, clipped."""
    per_draw = 10_000
    for free in (2 * GiB, 40 * GiB, 3 * GiB + 12345):
        n = chunks.per_device(free, per_draw)
        assert n & (n - 1) == 0 and chunks.MIN_PER_DEVICE <= n <= chunks.MAX_PER_DEVICE
        if chunks.MIN_PER_DEVICE < n < chunks.MAX_PER_DEVICE:
            assert n * per_draw <= chunks.MEMORY_FRACTION * free < 2 * n * per_draw, (free, n)
    assert chunks.per_device(1 << 10, per_draw) == chunks.MIN_PER_DEVICE  # too little memory: the floor
    assert chunks.per_device(1 << 50, per_draw) == chunks.MAX_PER_DEVICE
    assert chunks.per_device(None, per_draw) == chunks.DEFAULT_PER_DEVICE
    with pytest.raises(ValueError, match="bytes per draw"):
        chunks.per_device(GiB, 0)


def test_free_bytes_from_the_allocator():
    assert chunks.free_bytes(Device(stats={"bytes_limit": 10 * GiB, "bytes_in_use": 3 * GiB})) == 7 * GiB
    assert chunks.free_bytes(Device(stats=None)) is None
    assert chunks.free_bytes(Device(stats={"bytes_in_use": 1})) is None
    assert chunks.free_bytes(Device(fails=True)) is None


def test_bytes_per_draw_from_the_cell_shapes(cell):
    """A draw's state (Lane and Carry) holds its disturbance sequence: a longer one (a longer flight's
    capacity, ``Sim.n_dist_max``) needs more."""
    sim, inputs = cell
    state = chunks.state_bytes(sim, inputs)
    assert 1_000 < state < 100_000
    assert chunks.bytes_per_draw(sim, inputs) == pytest.approx(chunks.BUFFER_FACTOR * state, abs=1)
    longer = sim._replace(n_dist_max=4 * sim.n_dist_max)
    assert chunks.state_bytes(longer, inputs) >= state + 3 * sim.n_dist_max * 3 * 4  # a_seq: (n, 3) float32


def test_draws_per_call_per_backend(cell):
    """CPU: the measured 1024, whatever its memory; a GPU: its memory over the cell's bytes per
    draw, per device times the devices (the one with the least free memory sets it); no memory
    report: the default; no cell: a clear error."""
    sim, inputs = cell
    assert chunks.draws_per_call(jax.local_devices(), sim, inputs) == chunks.CPU_BATCH
    assert chunks.draws_per_call([Device("cpu", fails=True)], None, None) == chunks.CPU_BATCH
    per_draw = chunks.bytes_per_draw(sim, inputs)
    big, small = (Device(stats={"bytes_limit": g * GiB, "bytes_in_use": 0}) for g in (60, 6))
    assert chunks.draws_per_call([big], sim, inputs) == chunks.per_device(60 * GiB, per_draw)
    assert chunks.draws_per_call([big, small], sim, inputs) == 2 * chunks.per_device(6 * GiB, per_draw)
    assert chunks.draws_per_call([big], sim, inputs) > chunks.CPU_BATCH
    assert chunks.draws_per_call([Device(fails=True)], sim, inputs) == chunks.DEFAULT_PER_DEVICE
    with pytest.raises(ValueError, match="Sim and CellInputs"):
        chunks.draws_per_call([big], None, None)
    with pytest.raises(ValueError, match="no devices"):
        chunks.draws_per_call([], sim, inputs)
