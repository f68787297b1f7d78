# A Prometheus image for machines that cannot pull prom/prometheus: Debian bookworm's Prometheus
# binary (from the .deb that deploy/build.sh downloads) on the locally made base image. It runs
# like prom/prometheus: entry point /bin/prometheus, data in /prometheus, user nobody.
ARG BASE_IMAGE=bobmimic-base:bookworm
FROM ${BASE_IMAGE}
COPY prometheus promtool /bin/
RUN mkdir -p /prometheus /etc/prometheus && chown 65534:65534 /prometheus
USER 65534:65534
WORKDIR /prometheus
EXPOSE 9090
ENTRYPOINT ["/bin/prometheus"]
CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]
