"""Forward error correction for UDP version 2: a systematic Reed–Solomon erasure code over GF(2⁸)
with a Cauchy matrix (docs/icd.md section 8.3).

A block of k data shards and m parity shards, all S bytes long: parity row j is
    p_j = Σ_i C[j, i] · d_i      (byte by byte, in GF(2⁸)),   C[j, i] = 1 / (x_j ⊕ y_i),
with x_j = FEC_X0 + j and y_i = i. Every square submatrix of a Cauchy matrix is invertible, so any k
of the k + m shards give the k data shards back (the code is MDS). The field is GF(2)[x] modulo
x⁸ + x⁴ + x³ + x² + 1 (0x11D), addition is XOR.

Pure computation: no I/O. `combine` is the one compiled kernel (encode and decode are both a
GF(2⁸) matrix times a stack of shards).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import icd


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    exp = np.zeros(512, np.uint8)
    log = np.zeros(256, np.int32)
    x = 1
    for power in range(255):
        exp[power] = x
        log[x] = power
        x <<= 1
        if x & 0x100:
            x ^= icd.FEC_GF_POLY
    exp[255:510] = exp[:255]
    a = np.arange(256)
    mul = exp[(log[:, None] + log[None, :]) % 255].astype(np.uint8)
    mul[0, :] = 0
    mul[:, 0] = 0
    inv = np.zeros(256, np.uint8)
    inv[1:] = exp[(255 - log[1:]) % 255]
    assert np.all(mul[a[1:], inv[1:]] == 1)
    return exp, log, mul, inv


EXP, LOG, MUL, INV = _tables()         # MUL[a, b] = a · b; INV[a] = 1 / a (INV[0] unused)
MUL.flags.writeable = False
INV.flags.writeable = False


def mul(a: int, b: int) -> int:
    return int(MUL[a, b])


def cauchy(m: int, k: int) -> np.ndarray:
    """The (m, k) coefficients of a block's parity rows: C[j, i] = 1 / ((FEC_X0 + j) XOR i)."""
    if not (1 <= k <= icd.FEC_MAX_BLOCK_DATA and 0 <= m <= icd.FEC_MAX_BLOCK_PARITY):
        raise ValueError(f"a block has 1..{icd.FEC_MAX_BLOCK_DATA} data and 0..{icd.FEC_MAX_BLOCK_PARITY} "
                         f"parity shards, got k={k}, m={m}")
    x = icd.FEC_X0 + np.arange(m)[:, None]
    y = np.arange(k)[None, :]
    return INV[x ^ y]


@njit(cache=True, nogil=True)
def _combine(coefs, sources, out, table):
    # four sources per pass over the output row: the row is loaded and stored once per four products
    rows, n = coefs.shape
    size = out.shape[1]
    for r in range(rows):
        acc = out[r]
        acc[:] = 0
        c = 0
        while c + 4 <= n:
            t0, t1, t2, t3 = table[coefs[r, c]], table[coefs[r, c + 1]], table[coefs[r, c + 2]], table[coefs[r, c + 3]]
            s0, s1, s2, s3 = sources[c], sources[c + 1], sources[c + 2], sources[c + 3]
            for t in range(size):
                acc[t] ^= t0[s0[t]] ^ t1[s1[t]] ^ t2[s2[t]] ^ t3[s3[t]]
            c += 4
        while c < n:
            t0, s0 = table[coefs[r, c]], sources[c]
            for t in range(size):
                acc[t] ^= t0[s0[t]]
            c += 1


def combine(coefs: np.ndarray, sources: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """out[r] = Σ_c coefs[r, c] · sources[c] over GF(2⁸): a (rows, n) uint8 matrix times n shards of S
    bytes (rows of a 2-D uint8 array, any row stride), giving (rows, S)."""
    coefs = np.ascontiguousarray(coefs, np.uint8)
    if out is None:
        out = np.empty((coefs.shape[0], sources.shape[1]), np.uint8)
    if coefs.shape[0]:
        _combine(coefs, sources, out, MUL)
    return out


def invert(matrix: np.ndarray) -> np.ndarray:
    """The inverse of a square matrix over GF(2⁸) (Gauss–Jordan); ValueError if it is singular."""
    a = np.array(matrix, np.uint8)
    n = a.shape[0]
    result = np.eye(n, dtype=np.uint8)
    for col in range(n):
        pivot = next((r for r in range(col, n) if a[r, col]), None)
        if pivot is None:
            raise ValueError("singular matrix")
        if pivot != col:
            a[[col, pivot]] = a[[pivot, col]]
            result[[col, pivot]] = result[[pivot, col]]
        scale = INV[a[col, col]]
        a[col] = MUL[scale, a[col]]
        result[col] = MUL[scale, result[col]]
        for r in range(n):
            factor = a[r, col]
            if r != col and factor:
                a[r] ^= MUL[factor, a[col]]
                result[r] ^= MUL[factor, result[col]]
    return result


def encode(data: np.ndarray, m: int) -> np.ndarray:
    """The m parity shards of a block whose k data shards are the rows of `data` (k, S)."""
    return combine(cauchy(m, data.shape[0]), data)


def recover(k: int, m: int, shards: dict) -> np.ndarray:
    """A block's k data shards (k, S) from any k of its shards: `shards` maps a shard's position
    (0..k-1 data, k..k+m-1 parity j = position - k) to its S bytes. ValueError if fewer than k."""
    missing = [i for i in range(k) if i not in shards]
    size = len(next(iter(shards.values())))
    data = np.zeros((k, size), np.uint8)
    for i in range(k):
        if i in shards:
            data[i] = np.frombuffer(shards[i], np.uint8)        # bytes, a memoryview or a uint8 row
    if not missing:
        return data
    parity_rows = [p - k for p in sorted(shards) if p >= k][:len(missing)]
    if len(parity_rows) < len(missing):
        raise ValueError(f"{len(missing)} data shards missing and {len(parity_rows)} parity shards to rebuild them")
    c = cauchy(m, k)
    present = [i for i in range(k) if i not in missing]
    # syndrome: what the missing shards contribute to each chosen parity row
    syndrome = np.empty((len(parity_rows), size), np.uint8)
    parity = np.stack([np.frombuffer(shards[k + j], np.uint8) for j in parity_rows])
    if present:
        combine(c[np.ix_(parity_rows, present)], data[present], syndrome)
        syndrome ^= parity
    else:
        syndrome[:] = parity
    data[missing] = combine(invert(c[np.ix_(parity_rows, missing)]), syndrome)
    return data
