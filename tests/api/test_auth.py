"""API keys and roles: admin ⊇ device ⊇ viewer."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from app.persistence.session import make_session_factory, session_scope
from app.services import api_keys
from tests.helpers.api import assert_problem
from tests.helpers.database import Keys

VENUE = {"name": "v", "size_x_m": 1, "size_y_m": 1, "size_z_m": 1}


def test_missing_or_unknown_key_is_401(client: TestClient) -> None:
    problem = assert_problem(client.get("/v1/venues"), 401, "X-API-Key")
    assert problem["type"].endswith("unauthenticated")
    assert client.get("/v1/venues").headers["www-authenticate"]
    assert_problem(client.get("/v1/venues", headers={"X-API-Key": "vlp_not-a-real-key"}), 401, "unknown")


def test_bearer_form_is_accepted(client: TestClient, keys: Keys) -> None:
    token = keys.viewer["X-API-Key"]
    assert client.get("/v1/venues", headers={"Authorization": f"Bearer {token}"}).status_code == 200


def test_roles(client: TestClient, keys: Keys) -> None:
    for role_headers in (keys.viewer, keys.device):
        assert client.get("/v1/venues", headers=role_headers).status_code == 200
        assert_problem(client.post("/v1/venues", json=VENUE, headers=role_headers), 403, "admin")
        assert_problem(client.get("/v1/controllers", headers=role_headers), 403)
    assert client.post("/v1/venues", json=VENUE, headers=keys.admin).status_code == 201
    assert client.get("/v1/controllers", headers=keys.admin).status_code == 200


def test_revoked_key_is_401(client: TestClient, keys: Keys, database) -> None:
    factory = make_session_factory(database.engine)
    with session_scope(factory) as session:
        row = api_keys.authenticate(session, keys.viewer["X-API-Key"])
        assert row is not None
        api_keys.revoke_key(session, str(row.id))
    assert_problem(client.get("/v1/venues", headers=keys.viewer), 401, "revoked")


def test_keys_are_stored_hashed(keys: Keys, database) -> None:
    from sqlalchemy import select

    from app.persistence.models import ApiKey

    with database.engine.connect() as connection:
        hashes = list(connection.scalars(select(ApiKey.key_hash)))
    plaintexts = [keys.admin["X-API-Key"], keys.device["X-API-Key"], keys.viewer["X-API-Key"]]
    assert not set(hashes) & set(plaintexts)
    assert sorted(hashes) == sorted(api_keys.hash_key(k) for k in plaintexts)


def test_bootstrap_admin_key_is_stored_once(settings: Settings) -> None:
    bootstrap = "bootstrap-admin-key-0123456789abcdef"
    with TestClient(create_app(settings.model_copy(update={"bootstrap_admin_key": bootstrap}))) as client:
        assert client.post("/v1/venues", json=VENUE, headers={"X-API-Key": bootstrap}).status_code == 201
    # restarting with the same setting does not add a second copy
    with TestClient(create_app(settings.model_copy(update={"bootstrap_admin_key": bootstrap}))) as client:
        assert client.get("/v1/venues", headers={"X-API-Key": bootstrap}).json()["total"] == 1


def test_bootstrap_key_is_ignored_once_an_admin_exists(settings: Settings, keys: Keys) -> None:
    bootstrap = "another-bootstrap-key-0123456789abcdef"
    with TestClient(create_app(settings.model_copy(update={"bootstrap_admin_key": bootstrap}))) as client:
        assert_problem(client.get("/v1/venues", headers={"X-API-Key": bootstrap}), 401)
