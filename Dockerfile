# kneebrace: REST API + clinician dashboard (what `make run` runs), on 0.0.0.0:8000.
FROM python:3.11-slim
WORKDIR /srv/kneebrace
COPY . .
RUN pip install --no-cache-dir .
ENV KNEEBRACE_DATA_DIR=/data
VOLUME /data
EXPOSE 8000
CMD ["kneebrace", "serve", "--host", "0.0.0.0", "--port", "8000"]
