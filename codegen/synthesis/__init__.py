"""Upper-layer synthesis: LMIs (lmi), controller recovery (recover), verification (verify),
orchestration and envelope (design)."""

from .design import MODES, Design, Envelope, envelope, from_controller, synthesize, synthesize_cached
from .recover import StateSpace
from .verify import Verification, closed_loop, gh2_norms, hinf_norm, verify

__all__ = ["MODES", "Design", "Envelope", "envelope", "from_controller", "synthesize", "synthesize_cached", "StateSpace", "Verification",
           "closed_loop", "gh2_norms", "hinf_norm", "verify"]
