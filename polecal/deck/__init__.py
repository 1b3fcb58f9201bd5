"""``polecal deck``: the keyboard-first terminal UI for deck checks (textual).

:class:`polecal.deck.app.DeckApp` shows one screen per job — devices, axis-check wizard,
coarse alignment, fine alignment, live fusion — over one :class:`polecal.deck.session.DeckSession`,
which runs the acquisition logger (:func:`acq.record.logger.run_logger`) in a thread worker and live
fusion (:mod:`fusion.live.feed`) in a thread of its own; the calibration itself is
:mod:`calib.axis_check`, :mod:`calib.coarse_align` and :mod:`calib.fine_align`, unchanged.
"""
