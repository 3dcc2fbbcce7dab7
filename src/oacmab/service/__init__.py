"""The mission service: a database of append-only events, an HTTP API and a web page.

A lander team runs ``oacmab serve --db URL``; the robot asks it for the next site and sends
its readings, scientists send their (possibly wrong) reports from a web page, and every state
change is an event committed before the request is answered. The beliefs are a deterministic
function of the event log (:mod:`oacmab.service.engine`), so ``oacmab mission replay``
recomputes them with the library and checks them against the served state.

Needs the ``serve`` extra (``pip install 'oacmab[serve]'``).
"""
