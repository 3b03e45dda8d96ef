/* teleop._slot.Slot: the sequence-ordered, one-slot handoff of teleop.inbox.Inbox, compiled.
 *
 * Every method is one C call that neither releases the GIL nor runs Python code before its state is
 * consistent, so each is atomic with respect to other Python threads: the producer (zenoh's receive
 * thread, possibly several) and the consumer (control loop) need no lock. The Python class
 * teleop.inbox._PySlot is the reference implementation (and the fallback without a C compiler);
 * tests run both on the same sequences.
 *
 * offer(item, seq) -> verdict: < 0 rejected (DUPLICATE = -1, OUT_OF_ORDER = -2); > 0 stored, with bit
 * OVERWROTE (2) when the previous item was never taken and RESYNCED (4) when the sender restarted
 * (seq went back for resync_after offers in a row).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

enum { STORED = 1, OVERWROTE = 2, RESYNCED = 4, DUPLICATE = -1, OUT_OF_ORDER = -2 };

typedef struct {
    PyObject_HEAD
    PyObject *latest; /* newest stored item, or NULL */
    int fresh;        /* latest not taken yet */
    long long last_seq;
    long long backwards;
    long long resync_after;
} Slot;

static int Slot_init(Slot *self, PyObject *args, PyObject *kw) {
    static char *names[] = {"resync_after", NULL};
    long long resync_after = 50;
    if (!PyArg_ParseTupleAndKeywords(args, kw, "|L", names, &resync_after)) return -1;
    if (resync_after < 1) {
        PyErr_SetString(PyExc_ValueError, "resync_after must be >= 1");
        return -1;
    }
    Py_CLEAR(self->latest);
    self->fresh = 0;
    self->last_seq = -1;
    self->backwards = 0;
    self->resync_after = resync_after;
    return 0;
}

static void Slot_dealloc(Slot *self) {
    Py_CLEAR(self->latest);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Slot_offer(Slot *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "offer(item, seq)");
        return NULL;
    }
    long long seq = PyLong_AsLongLong(args[1]);
    if (seq == -1 && PyErr_Occurred()) return NULL;
    int verdict = STORED;
    if (seq <= self->last_seq) {
        if (seq == self->last_seq) return PyLong_FromLong(DUPLICATE);
        if (++self->backwards < self->resync_after) return PyLong_FromLong(OUT_OF_ORDER);
        verdict |= RESYNCED;
    }
    self->backwards = 0;
    if (self->fresh) verdict |= OVERWROTE;
    PyObject *old = self->latest;
    self->latest = Py_NewRef(args[0]);
    self->fresh = 1;
    self->last_seq = seq;
    Py_XDECREF(old); /* state is consistent before anything can run in a destructor */
    return PyLong_FromLong(verdict);
}

static PyObject *Slot_take(Slot *self, PyObject *unused) {
    if (!self->fresh || self->latest == NULL) Py_RETURN_NONE;
    self->fresh = 0;
    return Py_NewRef(self->latest);
}

static PyObject *Slot_peek(Slot *self, PyObject *unused) {
    return Py_NewRef(self->latest ? self->latest : Py_None);
}

static PyObject *Slot_reset(Slot *self, PyObject *unused) {
    PyObject *old = self->latest;
    self->latest = NULL;
    self->fresh = 0;
    self->last_seq = -1;
    self->backwards = 0;
    Py_XDECREF(old);
    Py_RETURN_NONE;
}

static PyObject *Slot_get_last_seq(Slot *self, void *closure) { return PyLong_FromLongLong(self->last_seq); }

static PyMethodDef Slot_methods[] = {
    {"offer", (PyCFunction)(void (*)(void))Slot_offer, METH_FASTCALL, "offer(item, seq) -> verdict"},
    {"take", (PyCFunction)Slot_take, METH_NOARGS, "newest item not taken yet, or None"},
    {"peek", (PyCFunction)Slot_peek, METH_NOARGS, "newest stored item (taken or not), or None"},
    {"reset", (PyCFunction)Slot_reset, METH_NOARGS, "forget the item and the sequence state"},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Slot_getset[] = {
    {"last_seq", (getter)Slot_get_last_seq, NULL, "seq of the newest stored item (-1: none)", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject SlotType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "teleop._slot.Slot",
    .tp_basicsize = sizeof(Slot),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Sequence-ordered one-slot handoff (see teleop/inbox.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Slot_init,
    .tp_dealloc = (destructor)Slot_dealloc,
    .tp_methods = Slot_methods,
    .tp_getset = Slot_getset,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "teleop._slot",
                                    "Compiled one-slot handoff of teleop.inbox.", -1, NULL};

PyMODINIT_FUNC PyInit__slot(void) {
    if (PyType_Ready(&SlotType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddObjectRef(m, "Slot", (PyObject *)&SlotType) < 0 ||
        PyModule_AddIntConstant(m, "STORED", STORED) < 0 || PyModule_AddIntConstant(m, "OVERWROTE", OVERWROTE) < 0 ||
        PyModule_AddIntConstant(m, "RESYNCED", RESYNCED) < 0 ||
        PyModule_AddIntConstant(m, "DUPLICATE", DUPLICATE) < 0 ||
        PyModule_AddIntConstant(m, "OUT_OF_ORDER", OUT_OF_ORDER) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
