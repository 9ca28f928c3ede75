"""Keeping vessels apart: what a vessel senses of the vessels and charted obstacles around it
(contacts), the control barrier functions of its look-ahead point, and the safety filter that
changes the formation controller's inputs as little as keeps every contact clear.
"""
