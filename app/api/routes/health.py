"""Liveness and readiness."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text

from app import __version__

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Liveness: the process answers")
def healthz() -> dict[str, str]:
    return {"status": "ok", "version": __version__}


@router.get("/readyz", summary="Readiness: the database answers and is migrated", response_model=None)
def readyz(request: Request) -> dict[str, object] | JSONResponse:
    from app.persistence.migrate import current_revision

    engine = request.app.state.engine
    try:
        with engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        revision = current_revision(engine)
    except Exception as error:  # noqa: BLE001 -- readiness must report any failure, not raise
        return JSONResponse(
            {"status": "unavailable", "database": "unreachable", "detail": type(error).__name__},
            status_code=503,
        )
    if revision is None:
        return JSONResponse({"status": "unavailable", "database": "not migrated"}, status_code=503)
    return {"status": "ready", "database": engine.dialect.name, "schema_revision": revision}
