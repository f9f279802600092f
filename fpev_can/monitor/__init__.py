"""``fpev-can monitor``: the live view. ``model`` turns frames into figures (pure),
``sources`` plays a log or listens on a bus, ``app`` draws (Textual), ``output`` prints
JSON lines or a snapshot for scripts."""
