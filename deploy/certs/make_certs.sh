#!/usr/bin/env bash
# Make a private CA and the station certificates (master, aerial, router) for one omniteleop deployment.
#
# Usage: make_certs.sh [-o OUTDIR] [-d DAYS] [-s ROLE=SANS]... [-r ROLES] [-f]
#   -o OUTDIR   where to write (default ./certs); keys are created 0600, OUTDIR 0700
#   -d DAYS     validity of the station certificates (default 365; the CA gets 10x)
#   -s ROLE=SANS  subject alt names for ROLE, openssl syntax, e.g. -s aerial=DNS:aerial.local,IP:10.0.0.2
#               (default for each role: DNS:<role>). A station that *listens* must carry the DNS name or
#               IP address its peers put in their `tls/<host>:<port>` endpoint: zenoh verifies it
#               (verify_name_on_connect). rustls only matches SANs, never the CN.
#   -r ROLES    space-separated roles (default "master aerial router")
#   -f          overwrite an existing CA (default: reuse ca.key/ca.crt if present, so new stations can
#               be added to an existing deployment)
#
# Output: ca.crt (distribute to every host), ca.key (keep offline), <role>.crt, <role>.key.
# The certificate CN is the role name: zenoh access control matches it (`cert_common_names`).
# Certificates are ECDSA P-256, X.509 v3, EKU serverAuth+clientAuth (every station can be either end
# of a TLS link), keys PKCS#8 PEM -- what zenoh's rustls-based TLS link accepts.
set -euo pipefail

out=./certs
days=365
roles="master aerial router"
force=0
declare -A sans=()

usage() { sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit "${1:-0}"; }

while getopts "o:d:s:r:fh" opt; do
  case "$opt" in
    o) out=$OPTARG ;;
    d) days=$OPTARG ;;
    s) [[ $OPTARG == *=* ]] || { echo "make_certs.sh: -s needs ROLE=SANS, got '$OPTARG'" >&2; exit 2; }
       sans[${OPTARG%%=*}]=${OPTARG#*=} ;;
    r) roles=$OPTARG ;;
    f) force=1 ;;
    h) usage 0 ;;
    *) usage 2 ;;
  esac
done

command -v openssl >/dev/null || { echo "make_certs.sh: openssl not found" >&2; exit 1; }
[[ $days =~ ^[0-9]+$ ]] || { echo "make_certs.sh: -d must be a number of days" >&2; exit 2; }
for role in "${!sans[@]}"; do
  [[ " $roles " == *" $role "* ]] || { echo "make_certs.sh: -s for unknown role '$role'" >&2; exit 2; }
done

umask 077
mkdir -p "$out"
chmod 700 "$out"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

if [[ $force == 1 || ! -f $out/ca.key || ! -f $out/ca.crt ]]; then
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$out/ca.key" 2>/dev/null
  openssl req -new -x509 -key "$out/ca.key" -sha256 -days $((days * 10)) \
    -subj "/O=omniteleop/CN=omniteleop-ca" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -addext "subjectKeyIdentifier=hash" -out "$out/ca.crt"
  echo "made CA $out/ca.crt"
fi

for role in $roles; do
  san=${sans[$role]:-DNS:$role}
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$out/$role.key" 2>/dev/null
  openssl req -new -key "$out/$role.key" -subj "/O=omniteleop/CN=$role" -out "$tmp/$role.csr"
  cat >"$tmp/$role.ext" <<EXT
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth,clientAuth
subjectAltName=$san
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid
EXT
  openssl x509 -req -in "$tmp/$role.csr" -CA "$out/ca.crt" -CAkey "$out/ca.key" -CAcreateserial \
    -CAserial "$tmp/ca.srl" -sha256 -days "$days" -extfile "$tmp/$role.ext" -out "$out/$role.crt" 2>/dev/null
  openssl verify -CAfile "$out/ca.crt" "$out/$role.crt" >/dev/null
  echo "made $out/$role.crt (CN=$role, $san)"
done
chmod 600 "$out"/*.key
chmod 644 "$out"/*.crt
