"""Application certificates for the OPC UA server (and for test/integration clients).

The server's key and self-signed certificate are made on first start into
``var/opcua/`` (key mode 0600) and reused afterwards; a certificate that no
longer matches the application URI or host, or expires within 30 days, is
renewed (the key is kept, so clients that pinned the key see the same one).
Generation uses asyncua's own helpers (``asyncua.crypto.cert_gen``), which
follow OPC 10000-6 6.2.2 (URI in the subject alternative names, key usages).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from pathlib import Path

from asyncua.crypto import cert_gen
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.hazmat.primitives.serialization import Encoding
from cryptography.x509.oid import ExtendedKeyUsageOID

__all__ = ["ensure_certificate"]

_RENEW_BEFORE = datetime.timedelta(days=30)


def _alt_names(app_uri: str, hosts: list[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(app_uri)]
    for h in dict.fromkeys(hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    return names


def _usable(cert: x509.Certificate, app_uri: str) -> bool:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    uris = san.get_values_for_type(x509.UniformResourceIdentifier)
    left = cert.not_valid_after_utc - datetime.datetime.now(datetime.UTC)
    return app_uri in uris and left > _RENEW_BEFORE


def ensure_certificate(folder: Path, *, name: str, app_uri: str, hosts: list[str],
                       client: bool = False, days: int = 365) -> tuple[Path, Path]:
    """Return ``(cert.der, key.pem)`` in ``folder``, creating or renewing them as needed.

    Parameters
    ----------
    folder : Path
        Where ``<name>.der`` and ``<name>.pem`` live (created, mode 0700).
    name : str
        File stem and certificate common name.
    app_uri : str
        The application URI the certificate is bound to (must equal the application's).
    hosts : list of str
        Host names / IP addresses for the subject alternative names.
    client : bool
        Client certificate (``CLIENT_AUTH``) instead of a server one (both usages).
    """
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    cert_path, key_path = folder / f"{name}.der", folder / f"{name}.pem"
    if key_path.is_file():
        loaded = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
        if not isinstance(loaded, rsa.RSAPrivateKey):
            raise ValueError(f"{key_path}: not an RSA key (OPC UA Basic256Sha256 needs RSA); "
                             "delete it to have a new one made")
        key = loaded
    else:
        key = cert_gen.generate_private_key()
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(cert_gen.dump_private_key_as_pem(key))
        cert_path.unlink(missing_ok=True)
    if cert_path.is_file():
        cert = x509.load_der_x509_certificate(cert_path.read_bytes())
        if _usable(cert, app_uri):
            return cert_path, key_path
    usage = ([ExtendedKeyUsageOID.CLIENT_AUTH] if client else
             [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH])
    cert = cert_gen.generate_self_signed_app_certificate(
        key, name, {"organizationName": "lfinspect"}, _alt_names(app_uri, hosts), usage,
        days=days)
    tmp = cert_path.with_suffix(".tmp")
    tmp.write_bytes(cert.public_bytes(Encoding.DER))
    os.replace(tmp, cert_path)
    return cert_path, key_path
