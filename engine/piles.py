"""Pile sources: where a search's initial pile comes from (a reference seed, a ``.npy``
heightfield, or one pile of a Zarr array such as a plan's ``piles.zarr``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from wlplan.engine.schema import option
from wlplan.models.errors import InputError
from wlplan.models.heightfield import Heightfield


@dataclass(frozen=True)
class PileSource:
    """Where the initial pile comes from: a reference seed, a ``.npy`` file or a Zarr array."""

    seed: int | None = 0  # reference pile seed (0–9: the ten piles); None = nominal pile
    path: str | None = None  # .npy file or Zarr store; overrides ``seed``
    array: str | None = None  # array inside a Zarr store (default: the store's root array)
    # pile K of a [n, ny, nx] Zarr array, such as a plan's piles.zarr (K = 0: before the
    # first loading, K: after K loadings; negative counts from the end, as in Python).
    # Written in records only where one is given.
    index: int | None = option(default=None, omit=True, min=None)

    def label(self) -> str:
        if self.path is None:
            return "nominal" if self.seed is None else f"seed-{self.seed}"
        return (Path(self.path).stem + (f"-{self.array}" if self.array else "")
                + (f"-{self.index}" if self.index is not None else ""))

    def load(self) -> Heightfield:
        """The heightfield; InputError naming the problem for a bad file."""
        from wlplan.models.pile import reference_pile

        if self.path is None:
            return reference_pile(self.seed)
        p = Path(self.path)
        if not p.exists():
            raise InputError(f"pile file not found: {p}")
        ref = reference_pile(None, relax_to_repose=False)
        origin = ref.origin
        if p.suffix == ".npy" and self.index is not None:
            raise InputError(f"{p}: a pile index picks one pile of a Zarr array of piles; "
                             "a .npy file holds one pile (leave the index out)")
        if p.suffix == ".npy":
            try:
                z = np.load(p, allow_pickle=False)
            except (ValueError, OSError):
                # numpy's own message suggests allow_pickle, which is not the cure here
                raise InputError(f"cannot read {p} as a .npy array of heights (not a NumPy "
                                 ".npy file of numbers)") from None
        else:
            z, origin = _zarr_heights(p, self.array, origin, self.index)
        if p.suffix == ".npy" and z.shape != ref.shape:
            raise InputError(
                f"{p}: heightfield shape {z.shape} does not match the reference map {ref.shape}"
                " (a .npy file carries no origin; use a Zarr array with an 'origin' attribute)"
            )
        try:
            return Heightfield(z, origin, ref.cell)
        except InputError as exc:  # a job reads many piles: say which one is bad
            where = (f"{p}" + (f" array {self.array!r}" if self.array else "")
                     + (f" pile {self.index}" if self.index is not None else ""))
            raise InputError(f"{where}: {exc}") from None


def _zarr_heights(path: Path, array: str | None, origin, index: int | None = None):
    """Heights [ny, nx] m and origin (x m, y m) of a Zarr array, or of its pile ``index``
    where it holds [n, ny, nx] piles; InputError naming the store."""
    import zarr

    try:
        node = zarr.open(str(path), mode="r")
        group = not isinstance(node, zarr.Array)
        names = ", ".join(sorted(node.array_keys())) if group else ""
    except (KeyError, ValueError, OSError, TypeError) as exc:
        raise InputError(f"cannot read a heightfield from Zarr store {path}: {exc}") from None
    if group and array is None:
        raise InputError(f"{path} is a Zarr group: name its heightfield array (`wlplan plan "
                         f"--array NAME`, or array = \"NAME\" in a job); arrays in it: "
                         f"{names or 'none'}")
    if array is not None and not group:
        raise InputError(f"{path} is a single Zarr array, not a group: it has no array "
                         f"{array!r} (leave the array name out)")
    try:
        arr = node if array is None else node.get(array)
    except (KeyError, ValueError, OSError, TypeError) as exc:
        raise InputError(f"cannot read a heightfield from Zarr store {path}: {exc}") from None
    if not isinstance(arr, zarr.Array):
        raise InputError(f"{path} has no array {array!r}; arrays in it: {names or 'none'}")
    where = f"{path}" + (f" array {array!r}" if array else "")
    if arr.ndim not in (2, 3):
        raise InputError(f"{where} has shape {list(arr.shape)}: neither one pile [ny, nx] nor "
                         "a stack of piles [n, ny, nx]")
    if arr.ndim == 3 and index is None:
        raise InputError(f"{where} holds {arr.shape[0]} piles {list(arr.shape)} (a plan's "
                         "piles.zarr: before the first loading, then after each one); pick "
                         "one with --index K (index = K in a job; 0 = the initial pile)")
    if arr.ndim == 2 and index is not None:
        raise InputError(f"{where} holds one pile {list(arr.shape)}: an index applies to "
                         "[n, ny, nx] arrays of piles only (leave it out)")
    if index is not None and not -arr.shape[0] <= index < arr.shape[0]:
        raise InputError(f"{where} holds piles 0 to {arr.shape[0] - 1}; index {index} is "
                         "not one of them")
    # A chunk that is not there reads as the fill value: that is Zarr's own encoding of
    # an all-fill chunk (zarr 3 skips writing those by default), so flat ground at 0 m
    # may have no chunk file, and a store cannot tell that from a lost one.
    try:
        z = np.asarray(arr[...] if index is None else arr[index])
        origin = arr.attrs.get("origin", origin)
    except Exception as exc:  # noqa: BLE001 - codecs raise anything (zstd: RuntimeError)
        raise InputError(f"cannot read a heightfield from Zarr store {path}: damaged data "
                         f"({type(exc).__name__}: {exc})") from None
    if (not isinstance(origin, list | tuple) or len(origin) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in origin)):
        raise InputError(f"{path}: the 'origin' attribute must be two numbers (x m, y m), "
                         f"got {origin!r}")
    return z, tuple(origin)
