"""The status page's routes (``adapters/http_status``): loopback-only and operator-token access,
the login cookie, headers, the embedded data's escaping, the shipped assets, /metrics."""

from __future__ import annotations

import json
import logging
from datetime import UTC, datetime, timedelta

import pytest
from fastapi.testclient import TestClient

from adapters.dso.auth import TokenStore
from adapters.http_status import COOKIE, OperatorAccess, create_status_app, page_html

TOKEN = "operator-token-" + "y" * 20
OTHER_SITE = "other-site-token-" + "z" * 20
NOW = datetime(2026, 1, 5, 12, 0, tzinfo=UTC)
DOC = {"site_id": "b1", "fallback_level": "rules", "rooms": ["272"]}


def tokens() -> TokenStore:
    return TokenStore.from_records([
        {"name": "ops", "token": TOKEN, "sites": ["b1"]},
        {"name": "elsewhere", "token": OTHER_SITE, "sites": ["b2"]},
        {"name": "old", "token": "expired-token-" + "q" * 20, "sites": ["*"],
         "expires_at": (NOW - timedelta(days=1)).isoformat()}])


def app(mode: str, doc: dict | None = None):
    access = OperatorAccess(mode, tokens() if mode == "token" else None, site_id="b1",
                            clock=lambda: NOW)
    return create_status_app(snapshot=lambda: doc or DOC,
                             metrics=lambda: b"# HELP x y\n# TYPE x gauge\nx 1.0\n",
                             access=access)


def local(mode: str = "loopback", host: str = "127.0.0.1", **kw) -> TestClient:
    return TestClient(app(mode, **kw), client=(host, 50000), follow_redirects=False)


def test_loopback_mode_serves_local_clients_and_refuses_others():
    for host in ("127.0.0.1", "::1", "127.0.0.53", "::ffff:127.0.0.1"):
        c = local(host=host)
        assert c.get("/status").status_code == 200
        assert c.get("/status/data.json").json() == DOC
        assert c.get("/metrics").text.endswith("x 1.0\n")
    for host in ("192.168.10.7", "10.0.0.1", "testclient", "::ffff:192.168.1.2"):
        c = local(host=host)
        for path in ("/status", "/status/data.json", "/metrics"):
            r = c.get(path)
            assert r.status_code == 403, (host, path)
            assert "local clients only" in r.text
    # a token changes nothing in loopback mode: the address decides
    r = local(host="192.168.10.7").get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 403


def test_token_mode_needs_a_valid_token_for_this_site(caplog):
    c = local("token", host="192.168.10.7")
    caplog.set_level(logging.DEBUG)
    r = c.get("/status")  # a browser without the cookie: the login form
    assert r.status_code == 401 and "<form method='post' action='/status/login'>" in r.text
    r = c.get("/metrics")
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert c.get("/metrics", headers={"Authorization": "Bearer nope-" + "n" * 20}
                 ).status_code == 401
    assert c.get("/metrics", headers={"Authorization": "Bearer expired-token-" + "q" * 20}
                 ).json()["reason"] == "the token has expired"
    assert c.get("/status/data.json", headers={"Authorization": f"Bearer {OTHER_SITE}"}
                 ).status_code == 403
    ok = c.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status_code == 200 and ok.text.startswith("# HELP x y")
    assert ok.headers["content-type"] == "text/plain; version=0.0.4; charset=utf-8"
    assert c.get("/status/data.json", headers={"Authorization": f"bearer {TOKEN}"}).json() == DOC
    # loopback is no exception in token mode
    assert local("token").get("/status/data.json").status_code == 401
    logged = "\n".join(r.getMessage() for r in caplog.records)
    assert "refused a call to /metrics" in logged
    assert TOKEN not in logged and OTHER_SITE not in logged and "nope-" not in logged


def test_login_sets_a_strict_httponly_cookie_that_opens_the_page():
    c = local("token", host="192.168.10.7")
    bad = c.post("/status/login", content="token=wrong-" + "w" * 20,
                 headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert bad.status_code == 401 and "the token is not valid" in bad.text
    assert "wrong-" not in bad.text and COOKIE not in bad.headers.get("set-cookie", "")
    r = c.post("/status/login", content=f"token={TOKEN}",
               headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert r.status_code == 303 and r.headers["location"] == "/status"
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{COOKIE}=") and "HttpOnly" in cookie
    assert "SameSite=strict" in cookie and "Path=/" in cookie
    page = c.get("/status")  # the client keeps the cookie
    assert page.status_code == 200 and "id='status-data'" in page.text
    assert TOKEN not in page.text
    assert c.get("/status/data.json").json() == DOC
    out = c.post("/status/logout")
    assert out.status_code == 303 and 'Max-Age=0' in out.headers["set-cookie"].replace(
        "max-age", "Max-Age")
    c.cookies.clear()
    assert c.get("/status/data.json").status_code == 401
    big = c.post("/status/login", content="token=" + "x" * 5000,
                 headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert big.status_code == 401


def test_page_headers_escaping_and_shipped_assets():
    doc = {**DOC, "site_id": "b1</script><script>alert(1)</script>",
           "last_cycle": {"reason": "<img src=x onerror=alert(1)>"}}
    c = local(doc=doc)
    r = c.get("/status")
    assert r.status_code == 200
    csp = r.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "default-src 'none'" in csp
    assert "frame-ancestors 'none'" in csp and "unsafe-inline" not in csp
    assert r.headers["cache-control"] == "no-store"
    assert r.headers["x-content-type-options"] == "nosniff"
    assert "<script>alert(1)" not in r.text and "<img src=x" not in r.text
    embedded = r.text.split("id='status-data'>", 1)[1].split("</script>", 1)[0]
    assert json.loads(embedded) == doc  # escaped for HTML, the same JSON for the script
    assert "<script src='/status/static/status.js'>" in r.text
    assert "http://" not in r.text and "https://" not in r.text  # nothing from the internet
    js = c.get("/status/static/status.js")
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert "function chart(" in js.text and "innerHTML" not in js.text
    assert "http://" not in js.text.replace("http://www.w3.org/2000/svg", "")
    css = c.get("/status/static/status.css")
    assert css.status_code == 200 and css.headers["content-type"].startswith("text/css")
    assert "@import" not in css.text and "url(" not in css.text
    for bad in ("../routes.py", "..%2Froutes.py", "status.html", "__init__.py"):
        assert c.get(f"/status/static/{bad}").status_code == 404


def test_page_html_embeds_a_document_the_script_can_parse():
    html = page_html({"site_id": "x", "a": "</script>&<"})
    part = html.split("id='status-data'>", 1)[1].split("</script>", 1)[0]
    assert json.loads(part)["a"] == "</script>&<"


def test_access_needs_a_known_mode_and_tokens():
    with pytest.raises(ValueError, match="loopback"):
        OperatorAccess("open")
    with pytest.raises(ValueError, match="token file"):
        OperatorAccess("token")
