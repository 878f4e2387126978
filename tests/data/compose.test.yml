# Test override of docker-compose.yml (tests/test_deploy_docker.py): the eclipse/zenoh router image cannot be pulled
# where the test runs, so the router is a Zenoh session in router mode opened by the project image's Python, with
# the same config file (services/zenoh/router.json5: router mode, tcp/0.0.0.0:7447, multicast off; the Python
# package has no REST plugin, so the health check opens a client session instead of GET /@/router/local).
# Nothing else changes: the grounding server, the simulator and the controller run as docker-compose.yml says.
services:
  zenoh-router:
    image: ${SGNAV_IMAGE:-sgnav:latest}
    command:
      - python
      - -c
      - |
        import signal, zenoh
        stop = {signal.SIGTERM, signal.SIGINT}
        signal.pthread_sigmask(signal.SIG_BLOCK, stop)  # before zenoh's threads start: they inherit the mask
        session = zenoh.open(zenoh.Config.from_file("/etc/zenoh/router.json5"))
        print(f"zenoh router {session.zid()} listening on tcp/0.0.0.0:7447", flush=True)
        print(f"zenoh router stopping on signal {signal.sigwait(stop)}", flush=True)
        session.close()
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - import zenoh; zenoh.open(zenoh.Config.from_json5('{mode:"client",connect:{endpoints:["tcp/127.0.0.1:7447"],timeout_ms:2000}}')).close()
