/* A minimal C client for `jexo serve` (protocol versions 1 and 2, docs/protocol.md).
 *
 * Reads sensor samples from stdin, one per line: time then the 15 sensor values in wire
 * order (hip_l hip_r knee_l knee_r, dhip_l dhip_r dknee_l dknee_r, trunk,
 * tau_hip_l tau_hip_r tau_knee_l tau_knee_r, fsr_l fsr_r; SI units, flexion positive;
 * "nan" allowed). Sends each as one datagram, waits for the reference that answers it and
 * prints it on one line. Plain POSIX sockets; byte order handled explicitly. RATE_HZ
 * (optional) paces the samples at that rate on the monotonic clock, as an exoskeleton's
 * loop sends them (default: each sample as soon as the previous one is answered).
 *
 * Keyed (version 2, for a shared network): with $JEXO_SERVE_KEY set to the server's key
 * (64 hex digits, printed by `jexo serve --keyed`) every sample carries a stream id, a
 * counter and an HMAC-SHA256 tag, and only replies whose tag, stream and counter check out
 * are taken. SHA-256 (FIPS 180-4) and HMAC (RFC 2104) are implemented below, with no
 * library: `c_client --hmac KEY_HEX MESSAGE_HEX` prints a tag (tested on RFC 4231's cases).
 *
 *   cc -O2 -o c_client examples/c_client.c && ./c_client 127.0.0.1 9333 333 < samples.txt
 *   JEXO_SERVE_KEY=$(cat key.hex) ./c_client 10.0.0.2 9333 333 < samples.txt
 */
#include <arpa/inet.h>
#include <fcntl.h>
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
#define KEY_SIZE 32        /* keyed (version 2): HMAC-SHA256 key, */
#define SUFFIX_SIZE 16     /* then "<QQ": stream id, counter, after the message, */
#define TAG_SIZE 32        /* then the tag over every byte before it */

/* --- SHA-256 (FIPS 180-4) ------------------------------------------------------------- */
typedef struct {
  uint32_t h[8];
  uint8_t block[64];
  uint64_t length; /* bytes hashed so far */
  size_t used;     /* bytes in block */
} sha256_ctx;

static const uint32_t SHA256_K[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4,
    0xab1c5ed5, 0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe,
    0x9bdc06a7, 0xc19bf174, 0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f,
    0x4a7484aa, 0x5cb0a9dc, 0x76f988da, 0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7,
    0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967, 0x27b70a85, 0x2e1b2138, 0x4d2c6dfc,
    0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85, 0xa2bfe8a1, 0xa81a664b,
    0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070, 0x19a4c116,
    0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7,
    0xc67178f2};

static uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

static void sha256_block(sha256_ctx *c, const uint8_t *p) {
  uint32_t w[64], s[8];
  for (int i = 0; i < 16; i++)
    w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 |
           (uint32_t)p[4 * i + 2] << 8 | p[4 * i + 3];
  for (int i = 16; i < 64; i++) {
    uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
    uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
    w[i] = w[i - 16] + s0 + w[i - 7] + s1;
  }
  memcpy(s, c->h, sizeof s);
  for (int i = 0; i < 64; i++) {
    uint32_t t1 = s[7] + (rotr(s[4], 6) ^ rotr(s[4], 11) ^ rotr(s[4], 25)) +
                  ((s[4] & s[5]) ^ (~s[4] & s[6])) + SHA256_K[i] + w[i];
    uint32_t t2 = (rotr(s[0], 2) ^ rotr(s[0], 13) ^ rotr(s[0], 22)) +
                  ((s[0] & s[1]) ^ (s[0] & s[2]) ^ (s[1] & s[2]));
    memmove(s + 1, s, 7 * sizeof s[0]);
    s[4] += t1;
    s[0] = t1 + t2;
  }
  for (int i = 0; i < 8; i++) c->h[i] += s[i];
}

static void sha256_init(sha256_ctx *c) {
  static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  memcpy(c->h, h0, sizeof h0);
  c->length = 0;
  c->used = 0;
}

static void sha256_update(sha256_ctx *c, const uint8_t *p, size_t n) {
  c->length += n;
  while (n > 0) {
    size_t take = 64 - c->used < n ? 64 - c->used : n;
    memcpy(c->block + c->used, p, take);
    c->used += take, p += take, n -= take;
    if (c->used == 64) {
      sha256_block(c, c->block);
      c->used = 0;
    }
  }
}

static void sha256_final(sha256_ctx *c, uint8_t out[32]) {
  uint64_t bits = c->length * 8;
  uint8_t pad[72] = {0x80};
  size_t n = (c->used < 56 ? 56 : 120) - c->used; /* 0x80, zeros, up to 56 mod 64 */
  for (int i = 0; i < 8; i++) pad[n + i] = (uint8_t)(bits >> (56 - 8 * i));
  sha256_update(c, pad, n + 8);
  for (int i = 0; i < 8; i++)
    for (int j = 0; j < 4; j++) out[4 * i + j] = (uint8_t)(c->h[i] >> (24 - 8 * j));
}

/* --- HMAC-SHA256 (RFC 2104) ----------------------------------------------------------- */
static void hmac_sha256(const uint8_t *key, size_t key_n, const uint8_t *msg, size_t n,
                        uint8_t out[32]) {
  uint8_t k[64] = {0}, pad[64], inner[32];
  sha256_ctx c;
  if (key_n > 64) { /* a key longer than the block is hashed first */
    sha256_init(&c);
    sha256_update(&c, key, key_n);
    sha256_final(&c, k);
  } else {
    memcpy(k, key, key_n);
  }
  for (int i = 0; i < 64; i++) pad[i] = k[i] ^ 0x36;
  sha256_init(&c);
  sha256_update(&c, pad, 64);
  sha256_update(&c, msg, n);
  sha256_final(&c, inner);
  for (int i = 0; i < 64; i++) pad[i] = k[i] ^ 0x5c;
  sha256_init(&c);
  sha256_update(&c, pad, 64);
  sha256_update(&c, inner, 32);
  sha256_final(&c, out);
}

static int tags_equal(const uint8_t *a, const uint8_t *b) { /* constant time */
  uint8_t diff = 0;
  for (int i = 0; i < TAG_SIZE; i++) diff |= a[i] ^ b[i];
  return diff == 0;
}

static int nibble(char c) {
  return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10
         : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* Hex digits -> bytes; returns the byte count, or -1 if not hex of at most `max` bytes. */
static long from_hex(const char *text, uint8_t *out, size_t max) {
  size_t n = strlen(text);
  if (n % 2 || n / 2 > max) return -1;
  for (size_t i = 0; i < n / 2; i++) {
    int high = nibble(text[2 * i]), low = nibble(text[2 * i + 1]);
    if (high < 0 || low < 0) return -1;
    out[i] = (uint8_t)(high << 4 | low);
  }
  return (long)(n / 2);
}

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

static void pack_sensor(uint8_t *b, int version, uint32_t seq, double time_s,
                        const double *v) {
  memcpy(b, "JXSN", 4);
  put_le(b + 4, (uint64_t)version, 2);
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

/* The keyed stream: key, this run's random stream id, the counters both ways. */
typedef struct {
  int on;
  uint8_t key[KEY_SIZE];
  uint64_t stream, counter, last_reply;
  int replied; /* a reply was taken: last_reply is set */
  unsigned rejected;
} keyed_stream;

/* Appends stream id, counter and tag to a version-2 message of n bytes; the new size. */
static size_t seal(keyed_stream *k, uint8_t *b, size_t n) {
  put_le(b + n, k->stream, 8);
  put_le(b + n + 8, k->counter++, 8);
  hmac_sha256(k->key, KEY_SIZE, b, n + SUFFIX_SIZE, b + n + SUFFIX_SIZE);
  return n + SUFFIX_SIZE + TAG_SIZE;
}

/* 1 if a keyed reply's tag, stream id and counter check out (the counter is then taken). */
static int reply_checks_out(keyed_stream *k, const uint8_t *b) {
  uint8_t tag[TAG_SIZE];
  hmac_sha256(k->key, KEY_SIZE, b, REFERENCE_SIZE + SUFFIX_SIZE, tag);
  uint64_t counter = get_le(b + REFERENCE_SIZE + 8, 8);
  if (!tags_equal(tag, b + REFERENCE_SIZE + SUFFIX_SIZE) ||
      get_le(b + REFERENCE_SIZE, 8) != k->stream || (k->replied && counter <= k->last_reply))
    return 0;
  k->last_reply = counter;
  k->replied = 1;
  return 1;
}

/* Returns 1 if the datagram is the reference for `seq` (and prints it), 0 otherwise. */
static int print_reference(keyed_stream *k, const uint8_t *b, ssize_t n, uint32_t seq) {
  int version = k->on ? 2 : 1;
  ssize_t size = k->on ? REFERENCE_SIZE + SUFFIX_SIZE + TAG_SIZE : REFERENCE_SIZE;
  if (n != size || memcmp(b, "JXRF", 4) != 0 || get_le(b + 4, 2) != (uint64_t)version) {
    fprintf(stderr, "c_client: ignoring a %zd-byte datagram that is not a v%d reference\n", n,
            version);
    return 0;
  }
  if (k->on && !reply_checks_out(k, b)) {
    k->rejected++; /* forged, another stream's, replayed or reordered */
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

/* The stream id: 8 random bytes, so that a restarted client's stream is a new one. */
static uint64_t random_stream_id(void) {
  uint64_t id = 0;
  int fd = open("/dev/urandom", O_RDONLY);
  if (fd < 0 || read(fd, &id, sizeof id) != (ssize_t)sizeof id) {
    fprintf(stderr, "c_client: cannot read /dev/urandom for the stream id\n");
    exit(2);
  }
  close(fd);
  return id;
}

int main(int argc, char **argv) {
  if (argc == 4 && strcmp(argv[1], "--hmac") == 0) { /* the self-test: one tag in hex */
    static uint8_t key[4096], msg[65536];
    long key_n = from_hex(argv[2], key, sizeof key), n = from_hex(argv[3], msg, sizeof msg);
    uint8_t tag[TAG_SIZE];
    if (key_n < 0 || n < 0) {
      fprintf(stderr, "c_client: --hmac needs KEY_HEX and MESSAGE_HEX\n");
      return 2;
    }
    hmac_sha256(key, (size_t)key_n, msg, (size_t)n, tag);
    for (int i = 0; i < TAG_SIZE; i++) printf("%02x", tag[i]);
    printf("\n");
    return 0;
  }
  if (argc != 3 && argc != 4) {
    fprintf(stderr, "usage: %s HOST PORT [RATE_HZ] < samples.txt  (keyed: $JEXO_SERVE_KEY)\n"
            "       %s --hmac KEY_HEX MESSAGE_HEX\n", argv[0], argv[0]);
    return 2;
  }
  keyed_stream keyed = {0};
  const char *key_hex = getenv("JEXO_SERVE_KEY");
  if (key_hex != NULL && *key_hex != '\0') {
    if (from_hex(key_hex, keyed.key, KEY_SIZE) != KEY_SIZE) {
      fprintf(stderr, "c_client: $JEXO_SERVE_KEY must be %d hex digits\n", 2 * KEY_SIZE);
      return 2;
    }
    keyed.on = 1;
    keyed.stream = random_stream_id();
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

  uint8_t out[SENSOR_SIZE + SUFFIX_SIZE + TAG_SIZE], in[2048];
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
    pack_sensor(out, keyed.on ? 2 : 1, seq, time_s, v);
    size_t size = keyed.on ? seal(&keyed, out, SENSOR_SIZE) : SENSOR_SIZE;
    if (sendto(fd, out, size, 0, (struct sockaddr *)&server, sizeof server) < 0) {
      perror("c_client: sendto");
      return 1;
    }
    for (;;) {
      ssize_t n = recv(fd, in, sizeof in, 0);
      if (n < 0) { /* timeout: count it and go on with the next sample */
        lost++;
        break;
      }
      if (print_reference(&keyed, in, n, seq)) break;
    }
    seq++;
  }
  fprintf(stderr, "c_client: %u samples sent, %d replies lost, %u replies rejected\n", seq,
          lost, keyed.rejected);
  close(fd);
  return lost ? 1 : 0;
}
