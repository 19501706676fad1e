"""Poses out: pose JSON and fused NMEA over UDP and serial, the live Foxglove view."""
