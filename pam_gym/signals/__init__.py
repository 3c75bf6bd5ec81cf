"""Signals: position references (what to track), valve excitations (open-loop commands) and load disturbances
(external forces on the mass)."""
