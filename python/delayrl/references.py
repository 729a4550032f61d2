"""Exact references on the tabular tasks (Stormy Road, Frozen Lake, Cliff): ground truth
to check a Python agent against."""

from . import _core

#: ``q_star(name, r=None, tol=1e-10)``: the undelayed optimal ``q*`` (``S × A``).
q_star = _core.q_star
#: ``exact_belief(name, state, pending_actions, r=None)``: ``(P(s_t | I_t), P(ended))``.
exact_belief = _core.exact_belief
#: ``OptimalAmdp(name, delay, r=None)``: the optimal delayed policy, solved exactly, with
#: ``act``, ``q_values`` and ``value`` of ``(state, pending_actions)``.
OptimalAmdp = _core.OptimalAmdp
