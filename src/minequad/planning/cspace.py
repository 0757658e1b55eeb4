"""Configuration space, paper eq. (5), and its 1-D Gaussian blur.

C[k, i, j] = max of G over the cells whose centres lie in the robot's rectangle R centred on cell
(i, j) at heading theta_k = 2 pi k / headings (robot frame), and +inf if any of them is unknown
(NaN) or outside the window. The footprint of each heading (the lookup table of the paper) is a
binary kernel, so eq. (5) is exactly a grey dilation of G with that kernel: cv2.dilate does it,
NaN is mapped to +inf first so that max() makes any unknown cell give inf. A rectangle is its own
rotation by pi, so headings k and k + headings/2 share one dilation.

Then the paper blurs "along the y axis in order to push the robot towards the center of the
tunnel": the map is in the robot frame, so that is the robot's lateral axis (axis j), which is
across the tunnel while the robot walks along it. Cells above the cost threshold (walls, and
unknown = inf) enter the blur at the threshold and keep their own value after it: their admissible
neighbours get dearer towards the walls, up to the threshold and never past it, so the blur shapes
the cost without closing a passage the robot fits through.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from minequad.planning.config import PlannerConfig


@functools.lru_cache(maxsize=8)
def _footprints(cell: float, length: float, width: float, headings: int) -> tuple[np.ndarray, ...]:
    r = int(math.ceil(math.hypot(length, width) / 2 / cell))
    di, dj = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    x, y = di * cell, dj * cell
    out = []
    for k in range(headings):
        th = 2.0 * math.pi * (k % (headings // 2) if headings % 2 == 0 else k) / headings
        u = x * math.cos(th) + y * math.sin(th)  # offset in the rotated robot frame
        v = -x * math.sin(th) + y * math.cos(th)
        kern = (np.abs(u) <= length / 2 + 1e-9) & (np.abs(v) <= width / 2 + 1e-9)
        kern.setflags(write=False)
        out.append(kern)
    return tuple(out)


def footprints(cfg: PlannerConfig) -> tuple[np.ndarray, ...]:
    """Per heading, the (2r+1, 2r+1) boolean kernel: [r+di, r+dj] is in R(0, 0, theta_k)."""
    return _footprints(cfg.cell, cfg.length, cfg.width, cfg.headings)


def unknown_as_inf(G: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(G), G, np.inf).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _blind_mask(n: int, cell: float, radius: float) -> np.ndarray:
    x = (np.arange(n) - n // 2) * cell
    m = (x[:, None] ** 2 + x[None, :] ** 2) <= radius ** 2 + 1e-9
    m.setflags(write=False)
    return m


def fill_blind(G: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Unknown cells within ``blind_radius`` of the robot count as flat (G = 0).

    Our addition to Sec. V: no sensor sees the ground under the body, and on the Vision 60 the
    two ToF cameras, yawed apart, leave a wedge ahead of the nose unseen. While the robot walks
    these cells are known from earlier frames (eq. 3-4); at a standstill, e.g. at start-up, all
    of them would be unknown and every pose but the current one infinite, so the robot could
    neither step nor turn. Seen cells, walls and rocks included, are never changed."""
    if cfg.blind_radius <= 0:
        return G
    near = _blind_mask(G.shape[0], cfg.cell, cfg.blind_radius)
    out = G.copy()
    out[near & ~np.isfinite(G)] = 0.0
    return out


def _unique_headings(cfg: PlannerConfig) -> int:
    return cfg.headings // 2 if cfg.headings % 2 == 0 else cfg.headings


def footprint_max(G: np.ndarray, cfg: PlannerConfig, unique_only: bool = False) -> np.ndarray:
    """Eq. (5) before the blur: (headings, n, n) float32, inf where unknown is under the robot.

    With ``unique_only`` only the first headings/2 slices (the rest repeat them) are returned."""
    src = unknown_as_inf(G)
    kerns = footprints(cfg)
    half = _unique_headings(cfg)
    C = np.empty((half, *G.shape), dtype=np.float32)
    for k in range(half):
        cv2.dilate(src, kerns[k].astype(np.uint8), dst=C[k], borderType=cv2.BORDER_CONSTANT,
                   borderValue=float("inf"))
    return C if unique_only or half == cfg.headings else np.concatenate([C, C])


def gaussian_kernel(sigma: float) -> np.ndarray:
    r = max(int(math.ceil(3 * sigma)), 1)
    g = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def blur_y(C: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """1-D Gaussian along axis j (robot y) of every heading slice; cells above the threshold
    (inf included) enter at the threshold and come out unchanged."""
    if cfg.blur_sigma <= 0:
        return C
    thr = float(cfg.cost_threshold)
    flat = cv2.min(C.reshape(-1, C.shape[-1]), thr)
    out = cv2.filter2D(flat, -1, gaussian_kernel(cfg.blur_sigma)[None, :], borderType=cv2.BORDER_REPLICATE)
    # blurred values are <= thr < the cells kept above it, and >= 0 = what TOZERO leaves elsewhere
    above = cv2.threshold(C.reshape(flat.shape), thr, 0.0, cv2.THRESH_TOZERO)[1]
    return cv2.max(out, above).reshape(C.shape)


def configuration_space(G: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Eq. (5) plus the blur: (headings, n, n) float32 cost volume, inf = not traversable.

    The same operations as ``blur_y(footprint_max(G))``, done one heading slice at a time into
    preallocated slices: a 100 kB slice stays in cache through the five passes, where whole
    1.6 MB volumes per pass spill it (measured 1.4 ms against 3.5 ms)."""
    src = unknown_as_inf(G)
    kerns = footprints(cfg)
    half = _unique_headings(cfg)
    n0, n1 = G.shape
    out = np.empty((cfg.headings, n0, n1), dtype=np.float32)
    thr = float(cfg.cost_threshold)
    g = gaussian_kernel(cfg.blur_sigma)[None, :] if cfg.blur_sigma > 0 else None
    dil, low, blur = (np.empty((n0, n1), np.float32) for _ in range(3))
    for k in range(half):
        cv2.dilate(src, kerns[k].astype(np.uint8), dst=dil if g is not None else out[k],
                   borderType=cv2.BORDER_CONSTANT, borderValue=float("inf"))
        if g is None:
            continue
        cv2.min(dil, thr, dst=low)
        cv2.filter2D(low, -1, g, dst=blur, borderType=cv2.BORDER_REPLICATE)
        cv2.threshold(dil, thr, 0.0, cv2.THRESH_TOZERO, dst=low)
        cv2.max(blur, low, dst=out[k])
    if half < cfg.headings:
        out[half:] = out[:half]
    return out


def footprint_max_naive(G: np.ndarray, cfg: PlannerConfig, headings: list[int] | None = None) -> np.ndarray:
    """Eq. (5) the straightforward way: per heading, per cell, the max over its footprint cells."""
    src = unknown_as_inf(G)
    kerns = footprints(cfg)
    r = kerns[0].shape[0] // 2
    n0, n1 = G.shape
    pad = np.full((n0 + 2 * r, n1 + 2 * r), np.inf, dtype=np.float32)
    pad[r:r + n0, r:r + n1] = src
    ks = range(cfg.headings) if headings is None else headings
    C = np.full((cfg.headings, n0, n1), np.nan, dtype=np.float32)
    for k in ks:
        kern = kerns[k]
        for i in range(n0):
            for j in range(n1):
                C[k, i, j] = pad[i:i + 2 * r + 1, j:j + 2 * r + 1][kern].max()
    return C


def cost_volume(G: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """The C-space on the configured device: OpenCV on the CPU, or torch on ``cfg.cspace_device``."""
    if cfg.cspace_device == "cpu":
        return configuration_space(G, cfg)
    return configuration_space_torch(G, cfg, device=cfg.cspace_device).cpu().numpy()


def configuration_space_torch(G, cfg: PlannerConfig, device: str | None = None):
    """Eq. (5) plus the blur with torch (the paper ran this on the GPU): the same footprint max
    (bit-equal) and the same blur (equal to float rounding). ``G`` may be numpy or a tensor."""
    import torch
    import torch.nn.functional as F

    g = torch.as_tensor(np.asarray(G) if not isinstance(G, torch.Tensor) else G, dtype=torch.float32)
    if device is not None:
        g = g.to(device)
    g = torch.where(torch.isfinite(g), g, torch.full_like(g, float("inf")))
    kerns = footprints(cfg)
    r = kerns[0].shape[0] // 2
    n0, n1 = g.shape
    pad = F.pad(g[None, None], (r, r, r, r), value=float("inf"))
    patches = F.unfold(pad, kernel_size=2 * r + 1)[0]  # ((2r+1)^2, n0*n1), row-major kernel order
    half = _unique_headings(cfg)
    slices = []
    for k in range(half):
        idx = torch.as_tensor(np.flatnonzero(kerns[k]), device=g.device)
        slices.append(patches.index_select(0, idx).amax(0).reshape(n0, n1))
    C = torch.stack(slices)
    if half < cfg.headings:
        C = torch.cat([C, C])
    if cfg.blur_sigma <= 0:
        return C
    above = C > cfg.cost_threshold
    x = torch.clamp(C, max=cfg.cost_threshold).reshape(-1, 1, 1, n1)
    gk = torch.as_tensor(gaussian_kernel(cfg.blur_sigma), device=g.device)
    rk = gk.numel() // 2
    x = F.conv2d(F.pad(x, (rk, rk, 0, 0), mode="replicate"), gk.view(1, 1, 1, -1)).reshape(C.shape)
    return torch.where(above, C, x)


def lidar_blind_radius(lidar_height_m: float, lowest_elevation_rad: float) -> float:
    """How far from the robot the LiDAR's lowest beam first meets flat ground: inside it, a robot with
    no ToF camera sees no ground at all, so :func:`fill_blind` must reach at least this far for it to
    plan a first step from a standstill."""
    if lowest_elevation_rad >= 0 or lidar_height_m <= 0:
        return float("inf")
    return float(lidar_height_m / np.tan(-lowest_elevation_rad))
