"""The posterior's one cache (torchpwlfd.posterior_cache): bounded, cleared in one call, carried by
copies only as the learned mean on the training inputs, and safe under concurrent adaptation from
several Python threads (each result against the serial one within the solve's rounding bound)."""

from __future__ import annotations

import copy
import dataclasses
import threading

import pytest
import torch

import torchpwlfd as tp
from torchpwlfd.posterior_cache import FACTOR_CACHE_SIZE, GRID_CACHE_SIZE, LAYOUT_CACHE_SIZE, PosteriorCache

from .common import GRID, Y_VIA, _solved, curve

F64 = torch.float64


@pytest.fixture(scope="module")
def model():
    # a model of its own: these tests fill and clear its cache
    t = torch.linspace(0, 3, 150, dtype=F64)
    return tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])


def via_times(i: int) -> torch.Tensor:
    """Via times of layout ``i``: a distinct layout per ``i``."""
    return torch.tensor([0.3 + 0.01 * i, 1.4, 2.7 - 0.013 * i], dtype=F64)


def test_the_state_is_immutable_and_owns_one_cache(model):
    state = model.posterior_state()
    assert isinstance(state.cache, PosteriorCache)
    assert state.lock is state.cache.lock
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.mean_speed = torch.zeros((), dtype=F64)
    # the mean speed was given at construction: the model's buffer is that tensor
    assert state.mean_speed is model.mean_speed_


def test_every_cache_is_bounded(model):
    cache = model.posterior_state().cache
    for i in range(3 * FACTOR_CACHE_SIZE):
        model.adapt(tp.ViaPoints(t=via_times(i), y=Y_VIA))(GRID)
    for i in range(3 * GRID_CACHE_SIZE):
        model.posterior_state().mean_on_grid(torch.linspace(0, 3, 50 + i, dtype=F64))
    for b in range(1, LAYOUT_CACHE_SIZE + 10):
        model.adapt(tp.ViaPoints(t=via_times(0), y=Y_VIA.expand(b, 3, 2)))
    sizes = cache.sizes()
    assert sizes["factors"] == FACTOR_CACHE_SIZE
    assert sizes["grids"] == GRID_CACHE_SIZE
    assert 0 < sizes["layouts"] <= LAYOUT_CACHE_SIZE


def test_clear_forgets_everything_but_the_training_mean():
    t = torch.linspace(0, 3, 150, dtype=F64)
    fresh = tp.GPMovementPrimitive(kernel="rbf", noise_floor=1e-3).fit([tp.Demonstration(t, curve(t))])
    state = fresh.posterior_state()  # fit seeds the cache with the learned mean on the training inputs
    before = state.mean_on_grid(state.train_t)
    fresh.adapt(tp.ViaPoints(t=via_times(1), y=Y_VIA))(GRID)
    assert state.cache.sizes()["factors"] == 1 and state.cache.sizes()["grids"] == 2
    state.cache.clear()
    assert state.cache.sizes() == {"factors": 0, "grids": 1, "layouts": 0}
    assert state.cache.last_grid is None and state.cache.validated is None
    # the same tensor from the cache, not a recomputation
    assert state.mean_on_grid(state.train_t) is before


def test_copies_carry_a_fresh_cache(model):
    state = model.posterior_state()
    model.adapt(tp.ViaPoints(t=via_times(2), y=Y_VIA))(GRID)
    clone = copy.deepcopy(state)
    assert clone.cache is not state.cache and clone.lock is not state.lock
    assert clone.cache.sizes()["factors"] == 0 and clone.cache.last_grid is None
    # the same operations on copies of the same data: the same bits
    assert torch.equal(clone.mean_on_grid(GRID), state.mean_on_grid(GRID))  # same ops on copied data


def test_concurrent_adaptation_from_threads_matches_the_serial_results(model):
    layouts = [via_times(i) for i in range(FACTOR_CACHE_SIZE + 3)]  # more layouts than kept: evictions too
    grids = [GRID, torch.linspace(0.1, 2.9, 257, dtype=F64)]
    g = torch.Generator().manual_seed(5)
    jobs = [(i % len(layouts), i % 2, Y_VIA + 0.2 * torch.randn(3, 2, generator=g, dtype=F64)) for i in range(48)]

    def run(job):
        layout, grid, y = job
        return model.adapt(tp.ViaPoints(t=layouts[layout], y=y))(grids[grid])

    model.posterior_state().cache.clear()
    serial = [run(job) for job in jobs]
    model.posterior_state().cache.clear()
    results: dict[int, torch.Tensor] = {}
    errors: list[BaseException] = []
    stop = threading.Event()

    def worker(k: int) -> None:
        try:
            for i in range(k, len(jobs), 4):
                results[i] = run(jobs[i])
        except BaseException as error:  # reported below, on the test's thread
            errors.append(error)

    def clearer() -> None:  # clear() while others adapt: entries held by a running adaptation stay valid
        while not stop.is_set():
            model.posterior_state().cache.clear_factors()
            stop.wait(0.002)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)] + [threading.Thread(target=clearer)]
    for thread in threads:
        thread.start()
    for thread in threads[:-1]:
        thread.join()
    stop.set()
    threads[-1].join()
    assert not errors, errors
    assert sorted(results) == list(range(len(jobs)))
    for i, (layout, grid, y) in enumerate(jobs):
        adapted = model.adapt(tp.ViaPoints(t=layouts[layout], y=y))
        # cached or fresh factor and cross-covariance: each within c * M * eps * cond of the solve
        torch.testing.assert_close(results[i], serial[i], rtol=0, atol=_solved(adapted, serial[i]))
