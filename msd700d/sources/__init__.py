"""Input ports: serial lines and the rosserial link, read, stamped, recorded, decoded."""
