"""Signals: position references (what to track) and valve excitations (open-loop commands)."""
