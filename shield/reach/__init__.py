"""shield.reach: the verifier (Taylor models, networks, closed-loop reachability).

Pure computation, no I/O. Importing this package only imports light modules (numpy).
"""

# Taylor models (engineer TM)
from shield.reach.arithmetic import add, affine, neg, scale, sub, where
from shield.reach.basis import MonomialBasis
from shield.reach.bounds import bound, is_finite, poly_range
from shield.reach.compose import compose_univariate
from shield.reach.elementary import TaylorDomainError
from shield.reach.evaluate import evaluate
from shield.reach.ops import NUMPY_OPS, TM_OPS, Ops
from shield.reach.products import square, tm_mul
from shield.reach.symbolic import absorb_symbols, drop_symbols, shrink_symbols, symbolize
from shield.reach.taylor_model import TaylorModel, TaylorModelError, concatenate, stack

__all__ = [
    # Taylor models (engineer TM)
    "NUMPY_OPS",
    "TM_OPS",
    "MonomialBasis",
    "Ops",
    "TaylorDomainError",
    "TaylorModel",
    "TaylorModelError",
    "absorb_symbols",
    "add",
    "affine",
    "bound",
    "compose_univariate",
    "concatenate",
    "drop_symbols",
    "evaluate",
    "is_finite",
    "neg",
    "poly_range",
    "scale",
    "shrink_symbols",
    "square",
    "stack",
    "sub",
    "symbolize",
    "tm_mul",
    "where",
]

# networks (engineer NN)
from shield.reach.bernstein import (  # noqa: E402
    BernsteinFit,
    bernstein_fit,
    bernstein_relu,
    bernstein_sigmoid,
    bernstein_tanh,
)
from shield.reach.interval_propagation import interval_bounds  # noqa: E402
from shield.reach.loaders import load_network, network_from_torch  # noqa: E402
from shield.reach.network import Layer, Network, NetworkFormatError, network_forward  # noqa: E402
from shield.reach.nn_reach import (  # noqa: E402
    NetworkReachSettings,
    network_output_bounds,
    propagate_network,
)

__all__ += [
    "BernsteinFit",
    "Layer",
    "Network",
    "NetworkFormatError",
    "NetworkReachSettings",
    "bernstein_fit",
    "bernstein_relu",
    "bernstein_sigmoid",
    "bernstein_tanh",
    "interval_bounds",
    "load_network",
    "network_forward",
    "network_from_torch",
    "network_output_bounds",
    "propagate_network",
]

# closed loop (engineer LOOP)
from shield.reach.closed_loop import (  # noqa: E402
    BatchReachResult,
    ClosedLoopProblem,
    Dynamics,
    ReachResult,
    ReachSettings,
    reach,
    reach_batch,
)
from shield.reach.integrate import IntegrationError, IntegrationSettings  # noqa: E402
from shield.reach.properties import (  # noqa: E402
    AlwaysConstraint,
    AvoidBox,
    GoalBox,
    SafeSetCheck,
    SafeSetProperty,
    StepEnclosure,
)
from shield.reach.refine import SplitResult, reach_with_splitting  # noqa: E402
from shield.reach.spec import ReachSpec, SpecError, load_spec  # noqa: E402
from shield.reach.verdict import Counterexample, Unknown, Verdict, Verified, Violated  # noqa: E402

__all__ += [
    "AlwaysConstraint",
    "AvoidBox",
    "BatchReachResult",
    "ClosedLoopProblem",
    "Counterexample",
    "Dynamics",
    "GoalBox",
    "IntegrationError",
    "IntegrationSettings",
    "ReachResult",
    "ReachSettings",
    "ReachSpec",
    "SafeSetCheck",
    "SafeSetProperty",
    "SpecError",
    "SplitResult",
    "StepEnclosure",
    "Unknown",
    "Verdict",
    "Verified",
    "Violated",
    "load_spec",
    "reach",
    "reach_batch",
    "reach_with_splitting",
]
