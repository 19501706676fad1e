"""The Foxglove view of a run: its channels and messages, live and exported."""
