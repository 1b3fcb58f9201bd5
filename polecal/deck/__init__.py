"""``polecal deck``: the keyboard-first terminal UI for deck checks (textual).

:class:`polecal.deck.app.DeckApp` shows one screen per job — devices, axis-check wizard,
coarse alignment — over one :class:`polecal.deck.session.DeckSession`, which runs the
acquisition logger (:func:`acq.logger.run_logger`) in a thread worker; the calibration
itself is :mod:`calib.axis_check` and :mod:`calib.coarse_align`, unchanged.
"""
