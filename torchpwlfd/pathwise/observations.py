"""Via-points as scalar observations per output dimension, in standardised units.

A value via-point is an order-0 observation; a velocity an order-1 one; a direction of travel a
velocity ``speed * direction`` plus a zero acceleration (order 2). NaN makes an observation
inactive. :func:`build_observations` validates and builds them; close via times are merged or
rejected by :func:`merge_close`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchpwlfd.posterior import RESOLUTION, PosteriorState
from torchpwlfd.posterior_cache import PosteriorCache
from torchpwlfd.viapoints import ViaPoints

__all__ = ["Observations", "build_observations", "merge_close", "check_time_range", "needs_merge"]


@dataclass
class Observations:
    """Scalar observations per dimension built from :class:`ViaPoints`, in standardised units.

    Attributes:
        times: `(*Bt, K)` observation times (``Bt`` empty when all sets share their times).
        orders: `(K,)` derivative order of each observation (0 value, 1 velocity, 2 acceleration).
        targets: `(*B, D, K)` target values (0 where inactive).
        active: `(*B, D, K)` which observations constrain the path.
        noise: `(*B, D, K)` observation noise variances.
        via_index: `(K,)` the via-point each observation comes from.
        blocks: ``(order, start, stop)`` of each block of observations (one block per order).
        all_active: every observation is active (no mask needed).
        any_noise: some observation has noise.
        time_key: the via times as floats when every set shares them (a cache key), else None.
    """

    times: torch.Tensor
    orders: torch.Tensor
    targets: torch.Tensor
    active: torch.Tensor
    noise: torch.Tensor
    via_index: torch.Tensor
    blocks: tuple[tuple[int, int, int], ...] = ()
    all_active: bool = False
    any_noise: bool = True
    time_key: tuple | None = None

    @property
    def order_arg(self) -> torch.Tensor | int:
        """The derivative orders as kernels take them: an int when all observations share one."""
        return self.blocks[0][0] if len(self.blocks) == 1 else self.orders

    def block_times(self, i: int) -> torch.Tensor:
        _, start, stop = self.blocks[i]
        return self.times[..., start:stop]


def _layout(cache: PosteriorCache, m: int, block_orders: tuple[int, ...], device) -> tuple[torch.Tensor, torch.Tensor]:
    """``orders`` and ``via_index`` vectors `(K,)` of a block layout, kept in the posterior's cache."""
    def build() -> tuple[torch.Tensor, torch.Tensor]:
        orders = torch.tensor([o for o in block_orders for _ in range(m)], dtype=torch.long, device=device)
        return orders, torch.arange(m, device=device).repeat(len(block_orders))

    return cache.layout(("orders", m, block_orders, str(device)), build)


def check_time_range(state: PosteriorState, times: list[float] | torch.Tensor) -> None:
    """Via times must lie in the demonstrated range (``times``: floats, or a tensor)."""
    lo, hi = state.time_range
    if isinstance(times, (list, tuple)):
        t_lo, t_hi = min(times), max(times)
    else:
        t_lo, t_hi = (float(v) for v in torch.aminmax(times))
    if t_lo < lo or t_hi > hi:
        bad = t_lo if t_lo < lo else t_hi
        raise ValueError(
            f"via_points time {bad:.6g} s lies outside the demonstrated range [{lo:.6g}, {hi:.6g}] s; "
            "pass extrapolate=True to allow it"
        )


def needs_merge(state: PosteriorState, times: list[float] | tuple[float, ...] | torch.Tensor) -> bool:
    """Whether two via times lie closer than the kernel resolves (then :func:`merge_close`)."""
    if isinstance(times, (list, tuple)):
        if len(times) < 2:
            return False
        ordered = sorted(times)
        return min(map(float.__sub__, ordered[1:], ordered[:-1])) < state.min_gap
    if times.shape[-1] < 2:
        return False
    ordered = times.sort(dim=-1).values
    return float((ordered[..., 1:] - ordered[..., :-1]).min()) < state.min_gap


def _check_vias(state: PosteriorState, vias: ViaPoints) -> None:
    if not isinstance(vias, ViaPoints):
        raise TypeError(f"via_points must be ViaPoints, got {type(vias).__name__}")
    if vias.dim != state.n_dims:
        raise ValueError(f"via_points have D = {vias.dim} but the primitive has D = {state.n_dims}")
    if vias.device != state.device:
        raise ValueError(f"via_points are on {vias.device} but the model is on {state.device}; move one with .to()")


def complete_values(state: PosteriorState, vias: ViaPoints) -> bool:
    """Exact values at every coordinate, times shared by every set, in the model's dtype: the
    common case, built in a few operations (:func:`value_observations`)."""
    return type(vias) is ViaPoints and vias.y is not None and vias.direction is None and vias.velocity is None \
        and vias.noise is None and vias._complete and vias.t.dim() == 1 and vias.y.dtype == state.dtype \
        and vias.y.shape[-1] == state.n_dims and vias.y.device == state.device


def value_observations(state: PosteriorState, vias: ViaPoints, times: list[float],
                       cache: PosteriorCache | None = None) -> Observations:
    """:func:`build_observations` for :func:`complete_values` via-points (already validated);
    the small layout tensors are kept in ``cache`` (default: the state's)."""
    cache = state.cache if cache is None else cache
    t, y = vias.t, vias.y
    m = len(times)
    targets = torch.addcmul(state.shift, y, state.inv_scale).transpose(-1, -2)  # (*B, D, M) standardised
    shape = targets.shape

    def build() -> tuple[torch.Tensor, ...]:
        orders, via_index = _layout(cache, m, (0,), t.device)
        return (orders, via_index, torch.ones((), dtype=torch.bool, device=t.device).expand(shape),
                torch.zeros((), dtype=t.dtype, device=t.device).expand(shape))

    orders, via_index, active, noise = cache.layout(("values", shape), build)
    return Observations(times=t, orders=orders, targets=targets, active=active, noise=noise, via_index=via_index,
                        blocks=((0, 0, m),), all_active=True, any_noise=False, time_key=tuple(times))


class _Blocks:
    """Accumulates observation blocks (one per derivative order) for :func:`build_observations`."""

    def __init__(self, state: PosteriorState):
        self.state = state
        self.zero = torch.zeros((), dtype=state.dtype, device=state.device)
        self.targets, self.active, self.noise, self.orders = [], [], [], []

    def add(self, order: int, value: torch.Tensor | None, act: torch.Tensor, var: torch.Tensor | None) -> None:
        """value `(*B, M, D)` data units (None: zeros) -> `(*B, D, M)` standardised, 0 where inactive."""
        s = self.state
        self.orders.append(order)
        a = act.transpose(-1, -2)
        if value is None:
            self.targets.append(self.zero.expand(a.shape))
        else:
            v = ((value - s.offset if order == 0 else value) / s.scale).transpose(-1, -2)
            self.targets.append(torch.nan_to_num(v) if order == 0 else v)
        self.active.append(a)
        self.noise.append(self.zero.expand(a.shape) if var is None else (var / s.scale.pow(2)).transpose(-1, -2))


def _derivative_blocks(state: PosteriorState, vias: ViaPoints, blocks: _Blocks, speed_factor: float) -> None:
    """Velocity (and zero-acceleration) blocks of direction / velocity via-points."""
    dt = state.dtype
    accel_active = None  # (*B, M, D): where the acceleration is fixed to zero
    if vias.direction is not None:
        direction = vias.direction.to(dt)
        rows = ~torch.isnan(direction[..., :1])
        unit = direction / direction.norm(dim=-1, keepdim=True)
        speed = vias.speed.to(dt).unsqueeze(-1) if vias.speed is not None else speed_factor * state.mean_speed
        velocity = unit * speed
        act = rows.expand_as(direction)
        if vias.zero_acceleration in (None, True):
            accel_active = act
        if vias.velocity is not None:
            given = ~torch.isnan(vias.velocity)
            velocity = torch.where(given, vias.velocity.to(dt), velocity)
            if vias.zero_acceleration:
                accel_active = act | given
            act = act | given
        blocks.add(1, torch.nan_to_num(velocity), act, None)
    elif vias.velocity is not None:
        velocity = vias.velocity.to(dt)
        act = ~torch.isnan(velocity)
        blocks.add(1, torch.nan_to_num(velocity), act, None)
        if vias.zero_acceleration:
            accel_active = act
    if accel_active is not None and bool(accel_active.any()):
        kernel = state.kernel
        if kernel.max_order < 2:
            raise ValueError(
                f"a direction constraint fixes the acceleration, which kernel {kernel.spec!r} cannot; "
                "fit with kernel='rbf' or 'matern52', or pass velocity= with zero_acceleration=False"
            )
        blocks.add(2, None, accel_active.expand(*vias.batch_shape, vias.n_points, state.n_dims), None)


def build_observations(state: PosteriorState, vias: ViaPoints, *, speed_factor: float = 2.0,
                       extrapolate: bool = False, check_resolution: bool = True,
                       cache: PosteriorCache | None = None) -> Observations:
    """Turn via-points into standardised scalar observations for a model's posterior ``state``
    (``model.posterior_state()``), validated: type, dimension, device, time range (unless
    ``extrapolate``), derivative orders the kernel supports, and (``check_resolution``) close
    via times merged or rejected. Small layout tensors are kept in ``cache`` (default: the
    state's :class:`~torchpwlfd.posterior_cache.PosteriorCache`)."""
    if not isinstance(state, PosteriorState):
        state = state.posterior_state()  # a fitted GPMovementPrimitive
    cache = state.cache if cache is None else cache
    values = complete_values(state, vias)  # implies what _check_vias checks
    if not values:
        _check_vias(state, vias)
    t = vias.t if values else vias.t.to(state.dtype)
    time_list = t.tolist() if t.dim() == 1 else None  # one transfer: range check and cache key
    if not extrapolate:
        check_time_range(state, time_list if time_list is not None else t)
    if values:
        obs = value_observations(state, vias, time_list, cache)
    else:
        obs = _general_observations(state, cache, vias, t, time_list, speed_factor)
    if check_resolution and needs_merge(state, time_list if time_list is not None else obs.block_times(0)):
        merge_close(obs, state.kernel.lengthscale)
    return obs


def _general_observations(state: PosteriorState, cache: PosteriorCache, vias: ViaPoints, t: torch.Tensor,
                          time_list: list | None, speed_factor: float) -> Observations:
    m = vias.n_points
    blocks = _Blocks(state)
    if vias.y is not None:
        y = vias.y.to(state.dtype)
        blocks.add(0, y, ~torch.isnan(y), None if vias.noise is None else vias.noise.to(state.dtype))
    _derivative_blocks(state, vias, blocks, speed_factor)
    cat = (lambda xs: xs[0] if len(xs) == 1 else torch.cat(xs, dim=-1))
    orders, via_index = _layout(cache, m, tuple(blocks.orders), state.device)
    obs = Observations(
        times=t if len(blocks.orders) == 1 else t.repeat(*([1] * (t.dim() - 1)), len(blocks.orders)),
        orders=orders, targets=cat(blocks.targets), active=cat(blocks.active), noise=cat(blocks.noise),
        via_index=via_index, blocks=tuple((order, i * m, (i + 1) * m) for i, order in enumerate(blocks.orders)),
        time_key=None if time_list is None else tuple(time_list),
    )
    obs.all_active = bool(obs.active.all())
    obs.any_noise = vias.noise is not None and bool((obs.noise > 0).any())
    top = max(blocks.orders)
    if top > 0 and state.kernel.max_order < top:
        raise ValueError(state.kernel._order_message(2 * top))
    return obs


def merge_close(obs: Observations, lengthscale: torch.Tensor) -> None:
    """Merge agreeing, reject contradicting observations closer than the kernel resolves (in place)."""
    t = obs.times
    same_order = obs.orders[:, None] == obs.orders[None, :]
    gap = (t.unsqueeze(-1) - t.unsqueeze(-2)).abs().unsqueeze(-3)  # (*Bt, 1, K, K)
    close = gap < RESOLUTION * lengthscale[:, None, None]
    upper = torch.ones_like(same_order).triu(1) & same_order
    exact = obs.noise <= 0
    both = (obs.active & exact).unsqueeze(-1) & (obs.active & exact).unsqueeze(-2)
    pairs = close & upper & both
    if not bool(pairs.any()):
        return
    scale = obs.targets.abs().amax(-1, keepdim=True).clamp_min(1.0)
    diff = (obs.targets.unsqueeze(-1) - obs.targets.unsqueeze(-2)).abs() > 1e-9 * scale.unsqueeze(-1)
    conflict = pairs & diff
    if bool(conflict.any()):
        idx = torch.nonzero(conflict)[0]
        i, j = int(idx[-2]), int(idx[-1])
        vi, vj = int(obs.via_index[i]), int(obs.via_index[j])
        raise ValueError(
            f"via_points {vi} and {vj} are {float(gap.reshape(-1, *gap.shape[-2:])[0, i, j]):.3g} s apart, closer than "
            f"the kernel resolves ({RESOLUTION:g} x lengthscale), with different targets; merge them or give them noise"
        )
    # agreeing duplicates: keep the first of each pair
    drop = pairs.any(-2)
    obs.active = obs.active & ~drop
    obs.all_active = False
    obs.targets = torch.where(obs.active, obs.targets, torch.zeros_like(obs.targets))
