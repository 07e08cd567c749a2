"""The wire between processes: the Zenoh key space and messages (``protocol``), session options (``link``),
and the client side (``client``, ``teleop``)."""
