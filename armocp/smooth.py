"""Smooth building blocks shared by the models."""

import casadi as ca


def softplus(x):
    """ln(1 + e^x), written overflow-free: a C-infinity max(x, 0); works on numbers and CasADi symbols."""
    return ca.fmax(x, 0.0) + ca.log1p(ca.exp(-ca.fabs(x)))
