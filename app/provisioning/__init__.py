"""Talking to LED transmitter controllers: the wire protocol, address allowlist, link and emulator.

No database or web types here; :mod:`app.services.provisioning` runs jobs on top of it.
"""
