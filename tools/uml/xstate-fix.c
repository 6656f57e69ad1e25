/*
 * LD_PRELOAD shim for Debian bookworm's User-Mode Linux (6.1) on CPUs with a large XSAVE area.
 *
 * UML saves and restores each guest thread's FPU state with PTRACE_GETREGSET/SETREGSET on
 * NT_X86_XSTATE and a fixed 2696-byte buffer. On CPUs with AMX the host's XSAVE area is
 * 11008 bytes and the host kernel rejects the short buffer with EFAULT, so the guest panics
 * as soon as init runs ("ptrace set fp regs failed, errno = 14"). Newer kernels size the
 * buffer from CPUID; this shim does it for UML: a short request is carried out with a
 * full-size buffer kept per UML buffer (UML has one per guest thread), and UML's part is
 * copied in or out. Every other call passes straight through; where the XSAVE area fits,
 * nothing changes.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/types.h>
#include <sys/uio.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

#define MAX_BUFFERS 4096
#define PROBE_SIZE (64 * 1024)

typedef long (*ptrace_fn)(enum __ptrace_request, pid_t, void *, void *);

static ptrace_fn real_ptrace;
static size_t host_size; /* 0 until learned */
static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;

struct full_buffer {
    void *uml_base; /* the buffer UML passes: the key */
    unsigned char *full;
};
static struct full_buffer buffers[MAX_BUFFERS];
static int buffer_count;

static void init_real(void) {
    if (!real_ptrace)
        real_ptrace = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
}

/* Learn the host's XSAVE size once: a GETREGSET with a large buffer reports it in iov_len. */
static void learn_size(pid_t pid) {
    if (host_size)
        return;
    unsigned char *probe = calloc(1, PROBE_SIZE);
    struct iovec iov = {probe, PROBE_SIZE};
    if (probe && real_ptrace(PTRACE_GETREGSET, pid, (void *)NT_X86_XSTATE, &iov) == 0)
        host_size = iov.iov_len;
    free(probe);
}

/* Caller holds the lock. */
static unsigned char *full_for(void *uml_base, int *fresh) {
    for (int i = 0; i < buffer_count; i++)
        if (buffers[i].uml_base == uml_base) {
            *fresh = 0;
            return buffers[i].full;
        }
    if (buffer_count == MAX_BUFFERS)
        return NULL;
    unsigned char *full = calloc(1, host_size);
    if (!full)
        return NULL;
    buffers[buffer_count].uml_base = uml_base;
    buffers[buffer_count].full = full;
    buffer_count++;
    *fresh = 1;
    return full;
}

long ptrace(enum __ptrace_request request, ...) {
    va_list ap;
    va_start(ap, request);
    pid_t pid = va_arg(ap, pid_t);
    void *addr = va_arg(ap, void *);
    void *data = va_arg(ap, void *);
    va_end(ap);
    init_real();

    int is_xstate = (request == PTRACE_GETREGSET || request == PTRACE_SETREGSET) &&
                    (long)addr == NT_X86_XSTATE && data != NULL;
    if (!is_xstate)
        return real_ptrace(request, pid, addr, data);

    struct iovec *uml_iov = data;
    pthread_mutex_lock(&lock);
    learn_size(pid);
    if (!host_size || uml_iov->iov_len >= host_size) {
        pthread_mutex_unlock(&lock);
        return real_ptrace(request, pid, addr, data);
    }
    int fresh = 0;
    unsigned char *full = full_for(uml_iov->iov_base, &fresh);
    if (!full) {
        pthread_mutex_unlock(&lock);
        return real_ptrace(request, pid, addr, data);
    }
    struct iovec iov = {full, host_size};
    long rc;
    if (request == PTRACE_GETREGSET) {
        rc = real_ptrace(PTRACE_GETREGSET, pid, addr, &iov);
        if (rc == 0)
            memcpy(uml_iov->iov_base, full, uml_iov->iov_len);
    } else {
        /* The state beyond UML's part comes from this thread's last read of it. */
        if (fresh)
            real_ptrace(PTRACE_GETREGSET, pid, addr, &iov);
        iov.iov_len = host_size;
        memcpy(full, uml_iov->iov_base, uml_iov->iov_len);
        rc = real_ptrace(PTRACE_SETREGSET, pid, addr, &iov);
    }
    pthread_mutex_unlock(&lock);
    return rc;
}
