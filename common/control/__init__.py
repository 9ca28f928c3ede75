"""The method: the leader's feasible reference (eqs. 2-3), the sliding-mode formation
controller (eqs. 5-21) with the crab that holds it in a current, the estimate of the current,
and one vessel's step around them.
"""
