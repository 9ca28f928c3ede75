"""Every value of a run: the Scenario, its strict parser and the ranges it checks, the vessel
types and the sea, generated fleets, Monte Carlo draws, and the message bounds a scenario
implies.
"""
