"""A MAVLink-speaking hexarotor simulator of the FPLIR (ArduCopter-like)."""
