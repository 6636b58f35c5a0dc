"""Packed rows: a compiled law's parameters, state and outputs, laid out by name.

A law's per-case kernel reads one row of floats per case (``params[i]``,
``state[i]``, ``out[i]``). :class:`Row` derives each field's offset from an
ordered list of names (and widths, for a filter's coefficients or state), so
no offset is numbered by hand; :attr:`Row.at` is a namedtuple of those
offsets, which numba reads as constants inside a kernel (``p[P.k3]``), and
:meth:`Row.pack` fills the rows by the same names in Python. A row built on
another (:meth:`Row.extend`) keeps the other's fields at the same offsets, so
a kernel written against the shared part reads either.

Keep a kernel's layout in the kernel's own module: numba's cache is keyed by
the module the kernel is in, so a layout changed elsewhere would not
invalidate it.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ehcli.api import CONTROLLER_INPUTS, Measurement, ReferenceSample

__all__ = ["INPUTS", "Row", "pack_inputs"]


class Row:
    """The layout of one row of floats: named fields, each of a width.

    Parameters
    ----------
    name : str
        The namedtuple's type name (for messages).
    fields : iterable of str or (str, int)
        The fields in order; a bare name is one float wide.
    base : Row, optional
        Fields that come first, at their offsets in ``base``.
    """

    def __init__(
        self, name: str, fields: Iterable[str | tuple[str, int]], base: Row | None = None
    ) -> None:
        entries = list(base.fields) if base is not None else []
        for field in fields:
            entries.append((field, 1) if isinstance(field, str) else field)
        offsets, at = [], 0
        for _, width in entries:
            offsets.append(at)
            at += width
        #: (name, width) of every field, in order
        self.fields: tuple[tuple[str, int], ...] = tuple(entries)
        #: floats in a row
        self.width = at
        self._offsets = dict(zip((field for field, _ in entries), offsets, strict=True))
        if len(self._offsets) != len(entries):
            raise ValueError(f"{name}: a field is named twice")
        #: each field's offset by attribute (and ``width``): a namedtuple numba reads
        offsets_type: Any = namedtuple(name, [*self._offsets, "width"])  # type: ignore[misc]
        self.at: Any = offsets_type(*offsets, at)  # type: ignore[call-arg]

    def extend(self, name: str, fields: Iterable[str | tuple[str, int]]) -> Row:
        """This row's fields, then ``fields``."""
        return Row(name, fields, base=self)

    def pack(self, n: int, values: Mapping[str, Any]) -> np.ndarray:
        """Rows for n cases, shape ``(n, width)``: each named field its value, the rest 0.0.

        Parameters
        ----------
        n : int
            Number of cases.
        values : mapping of str to float or ndarray
            A one-float field: a scalar or shape ``(n,)``; a wider one: shape
            ``(n, width)``. Every name must be a field.
        """
        rows = np.zeros((n, self.width))
        widths = dict(self.fields)
        for name, value in values.items():
            at, width = self._offsets[name], widths[name]
            array = np.asarray(value, dtype=np.float64)
            if width == 1:
                rows[:, at] = np.broadcast_to(array, (n,))
            else:
                rows[:, at : at + width] = np.broadcast_to(array, (n, width))
        return rows


#: The loop's inputs row (``CONTROLLER_INPUTS``), the same for every kernel.
INPUTS = Row("Inputs", CONTROLLER_INPUTS)


def pack_inputs(meas: Measurement, ref: ReferenceSample, inputs: np.ndarray) -> np.ndarray:
    """A sample's :data:`~ehcli.api.CONTROLLER_INPUTS` for every case, into ``inputs`` (n, 11).

    As the compiled loop gives them: NaN for what the measurement lacks,
    ``has_estimator`` 1.0 when the estimator's states are there.
    """
    for name in ("x", "p_load", "x_spool", "x_hat", "v_hat", "a_hat", "force_hat", "v_true"):
        value = getattr(meas, name)
        inputs[:, getattr(INPUTS.at, name)] = np.nan if value is None else value
    inputs[:, INPUTS.at.has_estimator] = 0.0 if meas.x_hat is None else 1.0
    inputs[:, INPUTS.at.F_d] = ref.F_d
    inputs[:, INPUTS.at.dF_d] = ref.dF_d
    return inputs
