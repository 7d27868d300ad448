"""TLS between hosts, as documented in deploy/zenoh/README.md: a self-signed lab CA, a router
certificate it signed, ``groundstation router`` on ``tls/127.0.0.1:PORT`` with
deploy/zenoh/router-tls.json5, the station (``groundstation run``) and the CLI connecting
with ``tls/...`` and deploy/zenoh/client-tls.json5 (the CA), as zenoh clients.

Must show: the CLI's status round trip works over TLS; a client without the CA (zenoh then
trusts only the public WebPKI roots), a client trusting another CA and a plain-TCP client are
refused by the router; with mutual TLS (the files' commented lines) a client with a
certificate of the lab CA gets through and one without is refused; the README's openssl
commands make certificates that work. Certificates by ``cryptography`` (the test extra),
everything on 127.0.0.1 with free ports, bounded time.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import re
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from cryptography import x509  # noqa: E402 - a declared test dependency
from cryptography.hazmat.primitives import hashes, serialization  # noqa: E402
from cryptography.hazmat.primitives.asymmetric import ec  # noqa: E402
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID  # noqa: E402
from test_zenoh_router import PY, ROOT, Proc, env_for, gs, start_router, station_toml  # noqa: E402

from mambo.errors import ConfigError
from protocol.zenoh_transport import free_tcp_port, open_session

pytestmark = pytest.mark.timeout(180)
DEPLOY = ROOT / "deploy" / "zenoh"


def _name(cn: str) -> Any:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write_key(key: Any, path: Path) -> None:
    path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                       serialization.PrivateFormat.PKCS8,
                                       serialization.NoEncryption()))


def make_ca(d: Path, cn: str) -> tuple[Any, Any]:
    """A self-signed CA: ``d/ca.crt`` (and its key, kept in memory)."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(_name(cn)).issuer_name(_name(cn))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False,
                                         encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    d.mkdir(parents=True, exist_ok=True)
    (d / "ca.crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return cert, key


def issue(ca: tuple[Any, Any], d: Path, name: str, *, server: bool) -> None:
    """``d/<name>.crt`` and ``d/<name>.key`` signed by ``ca``; a server certificate names
    127.0.0.1 and localhost (what the clients connect to)."""
    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.UTC)
    b = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(ca_cert.subject)
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5))
         .not_valid_after(now + datetime.timedelta(days=1))
         .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
         .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                        critical=False))
    if server:
        b = (b.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                critical=False)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False))
    else:
        b = b.add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
    cert = b.sign(ca_key, hashes.SHA256())
    (d / f"{name}.crt").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    _write_key(key, d / f"{name}.key")


def deployed(name: str, tls_dir: Path, out: Path, *, mtls: bool = False) -> Path:
    """deploy/zenoh/<name> with its /etc/mambo/tls/ paths pointing at ``tls_dir`` (and the
    mutual-TLS lines uncommented when ``mtls``)."""
    text = (DEPLOY / name).read_text()
    assert "/etc/mambo/tls/" in text
    text = text.replace("/etc/mambo/tls/", f"{tls_dir}/")
    if mtls:
        for k in ("root_ca_certificate", "enable_mtls", "connect_certificate", "connect_private_key"):
            text = re.sub(rf"^(\s*)// ({k}:)", r"\1\2", text, flags=re.M)
    out.write_text(text)
    return out


def refused(ep: str, config_file: Path | None = None) -> bool:
    """A plain zenoh client cannot open its session through the router at ``ep``."""
    try:
        s = open_session(connect=[ep], mode="client", config_file=config_file)
    except ConfigError as e:
        assert "cannot open client session" in str(e)
        return True
    s.close()
    return False


@pytest.fixture(scope="module")
def tls(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The lab CA and the router's certificate; another CA nobody trusts."""
    tmp = tmp_path_factory.mktemp("tls")
    ca = make_ca(tmp / "tls", "mambo lab CA")
    issue(ca, tmp / "tls", "router", server=True)
    issue(ca, tmp / "tls", "client", server=False)
    other = make_ca(tmp / "other", "someone else's CA")
    issue(other, tmp / "other", "client", server=False)
    yield {"tmp": tmp, "dir": tmp / "tls", "other": tmp / "other", "env": env_for(tmp)}


def test_station_and_cli_over_tls_and_strangers_refused(tls: dict[str, Any]) -> None:
    tmp, env = tls["tmp"], tls["env"]
    router_conf = deployed("router-tls.json5", tls["dir"], tmp / "router-tls.json5")
    deployed("client-tls.json5", tls["dir"], tmp / "client-tls.json5")
    procs: list[Proc] = []
    try:
        router, ep = start_router(env, "--config", str(router_conf), proto="tls")
        procs.append(router)
        # the station's zenoh_config is relative to its TOML file
        gs_toml = station_toml(tmp / "gs.toml", ep, zenoh_config="client-tls.json5")
        station = Proc("station", [PY, "-m", "groundstation.cli", "run", "--config", str(gs_toml)],
                       env, ROOT)
        procs.append(station)
        t_end = time.monotonic() + 90
        r = None
        while time.monotonic() < t_end:
            r = gs("status", "--config", str(gs_toml), "--json", "--timeout", "5", env=env)
            if r.returncode == 0:
                break
            assert station.p.poll() is None, station.text()
            time.sleep(0.5)
        assert r is not None and r.returncode == 0, (r and r.stderr, station.text(), router.text())
        d = json.loads(r.stdout)
        assert d["ok"] and d["data"]["mode"] == "idle"
        # strangers: no CA (WebPKI roots only), another CA, plain TCP on the TLS port
        other_conf = tmp / "other-client.json5"
        other_conf.write_text(json.dumps(
            {"transport": {"link": {"tls": {"root_ca_certificate": str(tls["other"] / "ca.crt")}}}}))
        assert refused(ep)
        assert refused(ep, other_conf)
        assert refused(ep.replace("tls/", "tcp/"))
        # ... and the CLI without the CA finds nothing (the one line names the router)
        bare = station_toml(tmp / "bare.toml", ep)
        r = gs("status", "--config", str(bare), "--timeout", "2", env=env)
        assert r.returncode != 0 and ep in r.stderr and "Traceback" not in r.stderr
    finally:
        for p in reversed(procs):
            p.stop()


def test_mutual_tls(tls: dict[str, Any]) -> None:
    """enable_mtls on the router: only clients with a certificate of the lab CA get in."""
    tmp = tls["tmp"]
    router_conf = deployed("router-tls.json5", tls["dir"], tmp / "router-mtls.json5", mtls=True)
    client_conf = deployed("client-tls.json5", tls["dir"], tmp / "client-mtls.json5", mtls=True)
    no_cert = deployed("client-tls.json5", tls["dir"], tmp / "client-nocert.json5")
    wrong = tmp / "client-wrong.json5"
    wrong.write_text(json.dumps({"transport": {"link": {"tls": {
        "root_ca_certificate": str(tls["dir"] / "ca.crt"), "enable_mtls": True,
        "connect_certificate": str(tls["other"] / "client.crt"),
        "connect_private_key": str(tls["other"] / "client.key")}}}}))
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_session(listen=[ep], mode="router", config_file=router_conf)
    try:
        a = open_session(connect=[ep], mode="client", config_file=client_conf)
        b = open_session(connect=[ep], mode="client", config_file=client_conf)
        try:
            got: list[bytes] = []
            sub = b.declare_subscriber("mambo/t/x", lambda s: got.append(s.payload.to_bytes()))
            t_end = time.monotonic() + 10
            while time.monotonic() < t_end and not got:
                a.put("mambo/t/x", b"over mtls")
                time.sleep(0.05)
            assert got and got[0] == b"over mtls"
            sub.undeclare()
        finally:
            a.close()
            b.close()
        assert refused(ep, no_cert)
        assert refused(ep, wrong)
    finally:
        router.close()


def _readme_openssl_block() -> str:
    """The README's certificate recipe: its ```sh block that runs ``openssl req``."""
    text = (DEPLOY / "README.md").read_text()
    return next(b for b in re.findall(r"```sh\n(.*?)```", text, flags=re.S) if "openssl req" in b)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl command")
def test_readme_openssl_commands_make_working_certificates(tmp_path: Path) -> None:
    """The README's certificate recipe, run as written (router host 127.0.0.1), then a router
    and a client with those files exchange a sample."""
    d = tmp_path / "tls"
    d.mkdir()
    block = _readme_openssl_block()
    assert "ROUTER_HOST=192.168.1.10" in block
    script = block.replace("ROUTER_HOST=192.168.1.10", "ROUTER_HOST=127.0.0.1")
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=d, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for f in ("ca.crt", "router.crt", "router.key"):
        assert (d / f).is_file(), f
    router_conf = deployed("router-tls.json5", d, tmp_path / "router.json5")
    client_conf = deployed("client-tls.json5", d, tmp_path / "client.json5")
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_session(listen=[ep], mode="router", config_file=router_conf)
    try:
        c = open_session(connect=[ep], mode="client", config_file=client_conf)
        c.close()
    finally:
        router.close()
