/* fmi2Instantiate's arguments, checked before pythonfmu sees them.
 *
 * Included by fmi2_status_shim.c.  pythonfmu 0.7 checks none of them, and each gap crashed
 * the host (measured, issue 20): a NULL resourceLocation or instanceName threw
 * std::logic_error (abort, exit 134); a non-UTF-8 instance name made Py_BuildValue fail and
 * pythonfmu call a NULL object (segfault); a wrong GUID or fmuType = fmi2ModelExchange were
 * accepted.  And pythonfmu decodes only "%20" of the resource URI and strips "file://": an FMU
 * unpacked in a folder whose name needs percent-encoding (a, #, %, [ ...), or given the URI
 * forms file:/path or file://localhost/path that FMI 2.0 (section 2.1.5, RFC 3986) allows,
 * found no slave file and crashed the same way.
 *
 * So fmi2Instantiate (fmi2_status_shim.c) refuses, with a logged message and NULL, what is not
 * valid, and hands pythonfmu (and start_python) a resource location in the one form pythonfmu
 * reads right: "file://" + the decoded absolute path.
 */

/* Whether the NUL-terminated s is valid UTF-8 (what Py_BuildValue("s") accepts): no
 * overlong forms, no surrogates, nothing above U+10FFFF. */
static int valid_utf8(const char *s)
{
    const unsigned char *p = (const unsigned char *)s;
    while (*p) {
        unsigned long c;
        int n;
        if (*p < 0x80) { p++; continue; }
        else if ((*p & 0xE0) == 0xC0) { c = *p & 0x1F; n = 1; }
        else if ((*p & 0xF0) == 0xE0) { c = *p & 0x0F; n = 2; }
        else if ((*p & 0xF8) == 0xF0) { c = *p & 0x07; n = 3; }
        else return 0;
        p++;
        for (int i = 0; i < n; i++, p++) {
            if ((*p & 0xC0) != 0x80)
                return 0;
            c = (c << 6) | (*p & 0x3F);
        }
        if ((n == 1 && c < 0x80) || (n == 2 && c < 0x800) || (n == 3 && c < 0x10000)
            || c > 0x10FFFF || (c >= 0xD800 && c <= 0xDFFF))
            return 0;
    }
    return 1;
}

static int hex_digit(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* The local absolute path that the resource location ``uri`` names, into out (cap bytes);
 * 0, or -1 with the reason in why.  Accepted: file:///path, file:/path,
 * file://localhost/path (the scheme and host in any case), every %XX decoded (RFC 3986);
 * also a plain absolute path, taken as it is (hosts that pass one work with pythonfmu).
 * Trailing slashes are dropped. */
static int resource_directory(const char *uri, char *out, size_t cap, char *why, size_t why_cap)
{
    const char *p = uri;
    int decode = 1;
    if (!strncasecmp(p, "file:", 5)) {
        p += 5;
        if (!strncmp(p, "//", 2)) {
            const char *host = p + 2, *slash = strchr(host, '/');
            size_t n = slash ? (size_t)(slash - host) : strlen(host);
            if (n && !(n == 9 && !strncasecmp(host, "localhost", 9))) {
                snprintf(why, why_cap, "its host '%.*s' is not this machine (a file URI names a "
                         "local folder: file:///path, file:/path or file://localhost/path)",
                         (int)(n > 200 ? 200 : n), host);
                return -1;
            }
            p = host + n;
        }
    } else if (*p == '/') {
        decode = 0;
    }
    if (*p != '/') {
        snprintf(why, why_cap, "it is not a file URI of an absolute path (valid: "
                 "file:///path, file:/path, file://localhost/path)");
        return -1;
    }
    size_t pos = 0;
    for (; *p; p++) {
        int hi, lo;
        char c = *p;
        if (decode && c == '%') {
            if ((hi = hex_digit(p[1])) < 0 || (lo = hex_digit(p[2])) < 0) {
                snprintf(why, why_cap, "'%%' at offset %ld is not followed by two hexadecimal "
                         "digits (RFC 3986 percent-encoding)", (long)(p - uri));
                return -1;
            }
            c = (char)(hi * 16 + lo);
            p += 2;
            if (!c) {
                snprintf(why, why_cap, "it encodes a NUL byte (%%00)");
                return -1;
            }
        }
        if (pos + 1 >= cap) {
            snprintf(why, why_cap, "the path is longer than %zu bytes", cap - 1);
            return -1;
        }
        out[pos++] = c;
    }
    while (pos > 1 && out[pos - 1] == '/')
        pos--;
    out[pos] = '\0';
    if (!valid_utf8(out)) {
        snprintf(why, why_cap, "the decoded path is not UTF-8 (pythonfmu 0.7 passes it to "
                 "Python as UTF-8 text)");
        return -1;
    }
    if (strstr(out, "%20")) {
        snprintf(why, why_cap, "the folder's name contains a literal '%%20', which pythonfmu "
                 "0.7 would read as a space: unpack the FMU elsewhere");
        return -1;
    }
    return 0;
}

/* Whether ``directory`` holds what pythonfmu opens: slavemodule.txt and the file it names. */
static int has_slave_files(const char *directory, char *why, size_t why_cap)
{
    char path[PATH_MAX], module[256] = "";
    snprintf(path, sizeof path, "%s/slavemodule.txt", directory);
    FILE *f = fopen(path, "r");
    if (!f) {
        snprintf(why, why_cap, "%.3000s is missing (%s): not the resources folder of this FMU",
                 path, strerror(errno));
        return -1;
    }
    if (!fgets(module, sizeof module, f))
        module[0] = '\0';
    fclose(f);
    module[strcspn(module, "\r\n")] = '\0';
    snprintf(path, sizeof path, "%s/%s.py", directory, module);
    if (!module[0] || !is_file(path)) {
        snprintf(why, why_cap, "%.3000s, the slave file that slavemodule.txt names, is missing",
                 path);
        return -1;
    }
    return 0;
}

/* This FMU's GUID: the guid attribute of modelDescription.xml, two folders above this
 * library (binaries/linux64/); "" where it cannot be read (nothing is then compared).  Read
 * once per library, under fmi2Instantiate's lock. */
static const char *own_guid(void)
{
    static char guid[128];
    static int read_once;
    if (read_once)
        return guid;
    read_once = 1;
    char path[PATH_MAX];
    own_directory(path, sizeof path);
    strncat(path, "../../modelDescription.xml", sizeof path - strlen(path) - 1);
    FILE *f = fopen(path, "r");
    if (!f)
        return guid;
    char head[8192];
    size_t n = fread(head, 1, sizeof head - 1, f);
    fclose(f);
    head[n] = '\0';
    const char *root = strstr(head, "<fmiModelDescription");
    const char *end = root ? strchr(root, '>') : NULL;
    const char *at = root ? strstr(root, " guid=\"") : NULL;
    if (at && end && at < end) {
        at += 7;
        const char *close = strchr(at, '"');
        if (close && (size_t)(close - at) < sizeof guid)
            memcpy(guid, at, (size_t)(close - at)), guid[close - at] = '\0';
    }
    return guid;
}

/* The reason fmi2Instantiate's arguments are refused, into why; 0 where they are valid (the
 * resource folder then in directory). */
static int check_instantiate_args(fmi2String name, fmi2Type type, fmi2String guid,
                                  fmi2String resources, char *directory, size_t cap, char *why,
                                  size_t why_cap)
{
    char reason[PATH_MAX + 256];
    if (!name || !name[0] || !valid_utf8(name)) {
        snprintf(why, why_cap, "fmi2Instantiate: instanceName is %s: it must be a non-empty "
                 "UTF-8 string", !name ? "NULL" : !name[0] ? "empty" : "not UTF-8");
        return -1;
    }
    if (type != fmi2CoSimulation) {
        snprintf(why, why_cap, "fmi2Instantiate: fmuType = %d%s is refused: this FMU is for "
                 "Co-Simulation only (fmi2CoSimulation = 1)", (int)type,
                 type == fmi2ModelExchange ? " (fmi2ModelExchange)" : "");
        return -1;
    }
    const char *own = own_guid();
    if (!guid || (own[0] && strcmp(guid, own))) {
        snprintf(why, why_cap, "fmi2Instantiate: GUID %s%.200s%s is not this FMU's: its "
                 "modelDescription.xml has guid \"%s\"", guid ? "\"" : "", guid ? guid : "NULL",
                 guid ? "\"" : "", own);
        return -1;
    }
    if (!resources) {
        snprintf(why, why_cap, "fmi2Instantiate: fmuResourceLocation is NULL: it must be the "
                 "URI of the FMU's resources folder (file:///path/resources)");
        return -1;
    }
    if (resource_directory(resources, directory, cap, reason, sizeof reason) != 0
        || has_slave_files(directory, reason, sizeof reason) != 0) {
        snprintf(why, why_cap, "fmi2Instantiate: fmuResourceLocation \"%.2000s\" is refused: %s",
                 resources, reason);
        return -1;
    }
    return 0;
}
