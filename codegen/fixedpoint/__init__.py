"""Fixed point (``fixed16``/``fixed32``) of the two-layer controller, in three modules by job:

:mod:`~codegen.fixedpoint.plan`     range analysis, Q formats, accumulator scaling, the checks of the
                                    quantized design (:func:`plan_fixed` -> :class:`FixedPlan`);
:mod:`~codegen.fixedpoint.bittrue`  bit-true integer models of the emitted C (:class:`FixedUpper`,
                                    :class:`FixedCurrentLoop`, :class:`FixedTwoLayer`) and their
                                    closed-loop deviation from float;
:mod:`~codegen.fixedpoint.render`   the C (:func:`render_fixed`, :func:`prefix_for`).

Imports point down: render -> bittrue -> plan. The public names are re-exported here
(``codegen.fixedpoint.FixedUpper`` ...).
"""

from .bittrue import (DEVIATION_FLOOR, DEVIATION_MARGIN, METRIC_KEYS, FixedCurrentLoop, FixedTwoLayer,
                      FixedUpper, _clamp, _fits, _rsr, closed_loop_deviation, quantize)
from .plan import (PRECISIONS, STATUS_NONFINITE, STATUS_OVERFLOW, STATUS_RANGE, STATUS_SATURATED, TIGHTEN,
                   UPPER_INPUTS, FixedPlan, Ranges, Row, Signal, _float_controllers, _upper_matrices,
                   check_quantized, i_ref_error_bound, l1_gains, plan_fixed, quantized_current_gains,
                   quantized_upper, simulated_peaks)
from .render import c_int, prefix_for, render_fixed

__all__ = ["DEVIATION_FLOOR", "DEVIATION_MARGIN", "METRIC_KEYS", "FixedCurrentLoop", "FixedTwoLayer",
           "FixedUpper", "closed_loop_deviation", "quantize", "PRECISIONS", "STATUS_NONFINITE",
           "STATUS_OVERFLOW", "STATUS_RANGE", "STATUS_SATURATED", "TIGHTEN", "UPPER_INPUTS", "FixedPlan",
           "Ranges", "Row", "Signal", "check_quantized", "i_ref_error_bound", "l1_gains", "plan_fixed",
           "quantized_current_gains", "quantized_upper", "simulated_peaks", "c_int", "prefix_for",
           "render_fixed", "_clamp", "_fits", "_rsr", "_float_controllers", "_upper_matrices"]
