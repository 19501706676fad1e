"""Fake devices on ptys for the simulator and the tests (they reuse the real codecs)."""
