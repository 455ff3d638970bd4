# kneebrace: REST API + clinician dashboard, i.e. what `make run` runs (`kneebrace serve --port 8000`).
# The only difference: it binds 0.0.0.0 inside the container so the port can be published
# (`docker run -p 127.0.0.1:8000:8000 -v kneebrace-data:/data ...`; open
# http://127.0.0.1:8000/viser/). viser itself stays on the container's loopback, reached only
# through the app's /viser/ proxy. .dockerignore keeps .venv, .git and patient data out.
#
# Deployment variables (docs/security.md, "Deployment"):
#   KNEEBRACE_DATA_DIR         database + first-start files (default /data, a volume; 0700)
#   KNEEBRACE_DATABASE_URL     unset: SQLite in the data dir; postgresql+psycopg://user@host/db
#   KNEEBRACE_ALLOWED_ORIGINS  the browser origin(s) of this server, e.g. https://kb.clinic.org
#                              (unset: http://127.0.0.1:8000 and http://localhost:8000 only)
#   KNEEBRACE_ALLOWED_HOSTS    Host header allow-list, e.g. kb.clinic.org (unset: loopback names;
#                              a request with another Host is refused with 400)
#   KNEEBRACE_COOKIE_SECURE    true behind HTTPS (the session cookie is then HTTPS-only)
FROM python:3.11-slim
RUN useradd --system --create-home --uid 10001 kneebrace \
    && mkdir -p /data && chown kneebrace:kneebrace /data && chmod 0700 /data
WORKDIR /srv/kneebrace
COPY . .
# Editable, as `make venv` installs it: assets/meshes and patient_profiles/examples (the demo
# patient) resolve from the source tree exactly as in a checkout. The science library plus the
# product (the app extra); the tests and docs tools stay out of the image.
RUN pip install --no-cache-dir -c constraints.txt -e '.[app]'
# Compile the closed-loop kernel into the image as the user that runs it (numba needs its cache
# directory writable even to load from it), so the first sample does not wait for the compiler;
# a host with another CPU model than the build machine's compiles once into the same directory.
ENV NUMBA_CACHE_DIR=/var/cache/kneebrace
RUN mkdir -p /var/cache/kneebrace && chown kneebrace:kneebrace /var/cache/kneebrace
USER kneebrace
RUN python -m kneebrace.kernel
# Database and first-start state outside the image. Without a terminal the one-time admin
# password is written to /data/initial-admin-password (0600), never to the container log.
ENV KNEEBRACE_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/health', timeout=4).status != 200)"]
CMD ["kneebrace", "serve", "--host", "0.0.0.0", "--port", "8000"]
