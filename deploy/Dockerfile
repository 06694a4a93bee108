# The fa-ddqn image, built with no base image (this project's machines have no registry):
# deploy/build-images.sh stages rootfs/ with the `fa-ddqn` binary and exactly the shared
# libraries `ldd` says it loads (glibc, libstdc++, libtorch and the CUDA runtime stubs its CPU
# build links), then runs `docker build` on that folder with this file.
FROM scratch
COPY rootfs/ /
ENV LD_LIBRARY_PATH=/opt/fa-ddqn/lib \
    RUST_LOG=info
WORKDIR /runs
ENTRYPOINT ["/usr/local/bin/fa-ddqn"]
CMD ["--help"]
