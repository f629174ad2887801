"""The DSO over OpenADR 3.1.0: the building as a VEN (README, "Connecting a DSO over OpenADR 3").

* ``channel`` — :class:`VenChannel`, the FlexChannel (worker thread, outbox, webhooks);
* ``client`` — the VTN's HTTP client: OAuth2 client credentials, bounded retries;
* ``mapping`` — events ⇄ FlexRequest / revocation, the building's messages → reports (pure);
* ``models`` — pydantic models of the fields used; ``outbox`` — reports kept on disk;
* ``schema`` — the copied specification (``spec/``) as JSON Schema validators;
* ``vtn_double`` — a VTN test double, strict about the specification (tests, the demo).
"""

from adapters.dso.openadr3.channel import CallbackSettings, VenChannel, VenSettings, read_secret

__all__ = ["CallbackSettings", "VenChannel", "VenSettings", "read_secret"]
