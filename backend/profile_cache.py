"""An in-process cache of profile descriptions: a profile read again costs no database query and no validation.

A stored profile's tables never change: nothing updates or deletes one (its patient, whose id it keeps, is
only ever archived; uploading its name again stores a new profile), so its description (``ProfilePublic``)
is cached by id with no expiry; retiring a profile, the one change its description sees, ``forget``s it.
The cache belongs to one app (``app.state``), since
ids are only unique within one database. What it holds stays right unless the database itself is edited
or replaced behind the running API.

Building a description validates the profile's feasibility report (a nested model), and on PostgreSQL
decoding the JSON costs too: for a list of 20 T1 profiles most of the server's time went there.
"""

from __future__ import annotations

from backend.schemas.profiles import ProfilePublic

MAX_ENTRIES = 10_000
"""Descriptions kept at most (a few kB each); when full, all are dropped and built again as read."""


class ProfileCache:
    """profile id -> ProfilePublic, shared by the threads of one app. The instances are shared too:
    nothing may change them."""

    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self.max_entries = max_entries
        self._entries: dict[int, ProfilePublic] = {}

    def get(self, profile_id: int) -> ProfilePublic | None:
        return self._entries.get(profile_id)

    def put(self, profile: ProfilePublic) -> None:
        if len(self._entries) >= self.max_entries:
            self._entries.clear()
        self._entries[profile.id] = profile

    def forget(self, profile_id: int) -> None:
        self._entries.pop(profile_id, None)

    def __len__(self) -> int:
        return len(self._entries)
