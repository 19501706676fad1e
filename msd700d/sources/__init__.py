"""Input ports: serial lines and the rosserial link, read, stamped, recorded, decoded;
and RTK corrections from an NTRIP caster, passed on to the GPS port."""
