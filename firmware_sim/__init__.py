"""Simulated CAN node of a piezo amplifier and encoder."""
