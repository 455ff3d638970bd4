# kneebrace: REST API + clinician dashboard, i.e. what `make run` runs (`kneebrace serve --port 8000`).
# The only difference: it binds 0.0.0.0 inside the container so the port can be published
# (`docker run -p 127.0.0.1:8000:8000 ...`; open http://127.0.0.1:8000/viser/). viser itself stays on
# the container's loopback, reached only through the app's /viser/ proxy.
FROM python:3.11-slim
WORKDIR /srv/kneebrace
COPY . .
# Editable, as `make venv` installs it: assets/meshes and patient_profiles/examples (the demo
# patient) resolve from the source tree exactly as in a checkout.
RUN pip install --no-cache-dir -c constraints.txt -e .
# Compile the closed-loop kernel into the image (kneebrace/kernel/__pycache__), so the first
# sample does not wait ~1 min for numba; a different CPU than the build machine's recompiles once.
RUN python -m kneebrace.kernel
# Database and first-start state outside the image; the one-time admin password is printed to the
# container log on the first start.
ENV KNEEBRACE_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
CMD ["kneebrace", "serve", "--host", "0.0.0.0", "--port", "8000"]
