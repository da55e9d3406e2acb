/* A minimal C client for `jexo serve` (protocol version 1, docs/protocol.md).
 *
 * Reads sensor samples from stdin, one per line: time then the 15 sensor values in wire
 * order (hip_l hip_r knee_l knee_r, dhip_l dhip_r dknee_l dknee_r, trunk,
 * tau_hip_l tau_hip_r tau_knee_l tau_knee_r, fsr_l fsr_r; SI units, flexion positive;
 * "nan" allowed). Sends each as one datagram, waits for the reference that answers it and
 * prints it on one line. Plain POSIX sockets; byte order handled explicitly. RATE_HZ
 * (optional) paces the samples at that rate on the monotonic clock, as an exoskeleton's
 * loop sends them (default: each sample as soon as the previous one is answered).
 *
 *   cc -O2 -o c_client examples/c_client.c && ./c_client 127.0.0.1 9333 333 < samples.txt
 */
#include <arpa/inet.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#define N_SENSOR 15
#define SENSOR_SIZE 148    /* "<4sHHIQd15d" */
#define REFERENCE_SIZE 360 /* "<4sHHIIQQd4d4d4d4d12d12d" */

static void put_le(uint8_t *p, uint64_t v, int n) {
  for (int i = 0; i < n; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static uint64_t get_le(const uint8_t *p, int n) {
  uint64_t v = 0;
  for (int i = 0; i < n; i++) v |= (uint64_t)p[i] << (8 * i);
  return v;
}
static void put_f64(uint8_t *p, double x) {
  uint64_t v;
  memcpy(&v, &x, 8);
  put_le(p, v, 8);
}
static double get_f64(const uint8_t *p) {
  uint64_t v = get_le(p, 8);
  double x;
  memcpy(&x, &v, 8);
  return x;
}
static uint64_t now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (uint64_t)t.tv_sec * 1000000000u + (uint64_t)t.tv_nsec;
}

static void pack_sensor(uint8_t *b, uint32_t seq, double time_s, const double *v) {
  memcpy(b, "JXSN", 4);
  put_le(b + 4, 1, 2);   /* version */
  put_le(b + 6, 0, 2);   /* flags, reserved */
  put_le(b + 8, seq, 4);
  put_le(b + 12, now_ns(), 8);
  put_f64(b + 20, time_s);
  for (int i = 0; i < N_SENSOR; i++) put_f64(b + 28 + 8 * i, v[i]);
}

static void print_array(const char *name, const uint8_t *p, int n) {
  printf(" %s=", name);
  for (int i = 0; i < n; i++) printf("%s%.17g", i ? "," : "", get_f64(p + 8 * i));
}

/* Returns 1 if the datagram is the reference for `seq` (and prints it), 0 otherwise. */
static int print_reference(const uint8_t *b, ssize_t n, uint32_t seq) {
  if (n != REFERENCE_SIZE || memcmp(b, "JXRF", 4) != 0 || get_le(b + 4, 2) != 1) {
    fprintf(stderr, "c_client: ignoring a %zd-byte datagram that is not a v1 reference\n", n);
    return 0;
  }
  if ((uint32_t)get_le(b + 8, 4) != seq) return 0; /* a late answer to an earlier sample */
  printf("ref seq=%u status=%u step=%u rtt_us=%.1f latency_us=%.1f", seq,
         (unsigned)get_le(b + 6, 2), (unsigned)get_le(b + 12, 4),
         (now_ns() - get_le(b + 16, 8)) / 1e3, get_f64(b + 32) * 1e6);
  print_array("theta_d", b + 40, 4);
  print_array("dtheta_d", b + 72, 4);
  print_array("K", b + 104, 4);
  print_array("D", b + 136, 4);
  print_array("mu_f", b + 168, 12);
  print_array("sigma_f", b + 264, 12);
  printf("\n");
  return 1;
}

int main(int argc, char **argv) {
  if (argc != 3 && argc != 4) {
    fprintf(stderr, "usage: %s HOST PORT [RATE_HZ] < samples.txt\n", argv[0]);
    return 2;
  }
  double rate_hz = argc == 4 ? atof(argv[3]) : 0.0;
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  struct sockaddr_in server = {0};
  server.sin_family = AF_INET;
  server.sin_port = htons((uint16_t)atoi(argv[2]));
  if (fd < 0 || inet_pton(AF_INET, argv[1], &server.sin_addr) != 1) {
    fprintf(stderr, "c_client: bad address %s\n", argv[1]);
    return 2;
  }
  struct timeval timeout = {1, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);

  uint8_t out[SENSOR_SIZE], in[2048];
  double time_s, v[N_SENSOR];
  uint32_t seq = 0;
  int lost = 0;
  uint64_t start_ns = now_ns();
  while (scanf("%lf", &time_s) == 1) {
    if (rate_hz > 0) { /* absolute pacing: sample seq is due at start + seq / rate */
      uint64_t due = start_ns + (uint64_t)(seq * 1e9 / rate_hz);
      struct timespec t = {(time_t)(due / 1000000000u), (long)(due % 1000000000u)};
      clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &t, NULL);
    }
    for (int i = 0; i < N_SENSOR; i++)
      if (scanf("%lf", &v[i]) != 1) {
        fprintf(stderr, "c_client: line %u needs %d values after time\n", seq + 1, N_SENSOR);
        return 2;
      }
    pack_sensor(out, seq, time_s, v);
    if (sendto(fd, out, sizeof out, 0, (struct sockaddr *)&server, sizeof server) < 0) {
      perror("c_client: sendto");
      return 1;
    }
    for (;;) {
      ssize_t n = recv(fd, in, sizeof in, 0);
      if (n < 0) { /* timeout: count it and go on with the next sample */
        lost++;
        break;
      }
      if (print_reference(in, n, seq)) break;
    }
    seq++;
  }
  fprintf(stderr, "c_client: %u samples sent, %d replies lost\n", seq, lost);
  close(fd);
  return lost ? 1 : 0;
}
