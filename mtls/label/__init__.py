"""``mtls label``: review mtls's detections and label fruit in the browser, starting from the detector's answers.

:mod:`~mtls.label.journal` (the append-only journal), :mod:`~mtls.label.state` (candidates, order, actions),
:mod:`~mtls.label.boxes` (split, fit and miss proposals), :mod:`~mtls.label.export` (boxes CSV, LFuji-air folder,
reviewed detections), :mod:`~mtls.label.session` (the files of one session), :mod:`~mtls.label.server` (the local
web application) and ``page.html`` (the page, every script inline).
"""
