# Image for the KubeRay manifests: Ray plus wlplan with its shipped weights and V-turn table.
# Build from the repository root:  docker build -f cluster/Dockerfile -t REGISTRY/wlplan:0.1.0 .
FROM rayproject/ray:2.61.0-py311-cpu
WORKDIR /app
COPY --chown=ray:users . /app
# /app itself is root-owned under builders other than BuildKit; pip builds in it.
USER root
RUN chown ray:users /app
USER ray
# The CPU index: the default build of the pinned torch is the multi-GB CUDA one.
RUN python -m pip install --no-cache-dir \
        --extra-index-url https://download.pytorch.org/whl/cpu /app
ENV RAY_USAGE_STATS_ENABLED=0
